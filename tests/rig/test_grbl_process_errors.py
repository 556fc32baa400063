"""The GRBL driver's faults cross the process boundary (rig.grbl.process) as themselves."""

from __future__ import annotations

import inspect

import pytest

from rig.grbl import errors as E
from rig.grbl.process import _pack_exc, _unpack_exc


def faults() -> list[BaseException]:
    out: list[BaseException] = [E.GrblError(15, "Travel exceeded", "$J=G91X999F100"),
                                E.GrblAlarm(1, "Hard limit")]
    for _, cls in inspect.getmembers(E, inspect.isclass):
        if issubclass(cls, BaseException) and cls not in (E.GrblError, E.GrblAlarm):
            out.append(cls(f"{cls.__name__} happened"))
    return out


@pytest.mark.parametrize("exc", faults(), ids=lambda e: type(e).__name__)
def test_every_fault_round_trips(exc: BaseException) -> None:
    back = _unpack_exc(*_pack_exc(exc))
    assert type(back) is type(exc) and str(back) == str(exc) and back.args == exc.args
    assert vars(back) == vars(exc)  # code, meaning, line of GrblError and GrblAlarm
    # what the loop catches them as
    for base in type(exc).__mro__:
        assert isinstance(back, base)


def test_the_multiple_base_faults_are_covered() -> None:
    """GrblTimeout and GrblDisconnected are also OSErrors: a RuntimeError.__new__ cannot make them."""
    names = {type(e).__name__ for e in faults() if isinstance(e, OSError)}
    assert {"GrblTimeout", "GrblDisconnected"} <= names
