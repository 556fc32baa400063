"""Every episode's label error (rms mm against the simulator's truth) of a study's runs, as CSV.

    python results/camera-clock/labels.py runs/camclock/12m > results/camera-clock/12m-labels.csv
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path


def main(study: str) -> None:
    out = csv.writer(sys.stdout, lineterminator="\n")
    out.writerow(["run_id", "episode", "label_error_rms_mm"])
    for row in csv.DictReader(open(Path(study) / "results.csv")):
        summary = json.loads((Path(study) / "runs" / row["run_id"] / "store" / "summary.json").read_text())
        for k, e in enumerate(summary["label_error_rms_mm"]):
            out.writerow([row["run_id"], k, f"{e:.6f}"])


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: labels.py STUDY_DIR")
    main(sys.argv[1])
