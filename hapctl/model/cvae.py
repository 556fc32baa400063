"""The paper's conditional VAE (section "Model Architecture"), in torch.

    encoder:  [x (57), f(c)] -> 300 -> 240 -> 192 -> 154 -> (mu, logvar) of q(z | x, c), z in R^6
    decoder:  [z (6),  f(c)] -> 154 -> 192 -> 240 -> 300 -> mean (57, sigmoid), logvar (1)

Every hidden layer is Linear -> leaky ReLU -> dropout (training only; `dropout_masks`). `c` is the
sensor position in mm; `f` scales it over the configured workspace (`plain`) or maps it to random
Fourier features (`fourier`); with `grid_cell_mm` > 0 a learnt feature grid read at the position
is appended (`grid_features`); with `motion_condition` the scaled velocity v is appended, and with
`motion_coupling = "gate"` the decoder's mean gets a term linear in v (`dec_gate`). The decoder's
output distribution is N(mean, sigma^2 I) with one scalar `logvar = log sigma^2` per input, softly
bounded to [logvar_min, logvar_max].

Loss per sample (averaged over the batch), consistent with the reparameterisation
z = mu + exp(0.5 logvar_z) * eps:

    NLL = 0.5 * (|x - mean|^2 / sigma^2 + D log sigma^2 + D log 2 pi)   = -log N(x; mean, sigma^2 I)
    KL  = 0.5 * sum_j (mu_j^2 + exp(logvar_z,j) - 1 - logvar_z,j)      = KL(q(z | x, c) || N(0, I))
    loss = NLL + kl_weight * KL

With `nll_beta` = beta > 0 the NLL of each sample is weighted by sigma^(2 beta), held constant in
the gradient and normalised to mean 1 over the batch (beta-NLL, Seitzer et al., ICLR 2022).

Every weight is initialised Kaiming-uniform with a = config.init_a (sqrt(5), torch's nn.Linear
default, by default) and every bias uniform in +-1/sqrt(fan_in), as nn.Linear does.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hapctl.model.config import ModelConfig

LOG_2PI = math.log(2.0 * math.pi)


def soft_bound(raw: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """A smooth map of `raw` into (lo, hi) that is the identity well inside the bounds."""
    inner = lo + F.softplus(raw - lo)
    return hi - F.softplus(hi - inner)


_U16 = 65536


def keep_probability(p: float) -> float:
    """The keep probability dropout uses: 1 - p rounded to a multiple of 2^-16 (16-bit draws)."""
    return round((1.0 - p) * _U16) / _U16


def dropout_masks(shapes: list[tuple[int, int]], p: float, generator: torch.Generator | None
                  ) -> list[torch.Tensor]:
    """Float masks of 0 and 1/keep for the given (rows, cols) shapes, keep with probability
    `keep_probability(p)`, all drawn at once.

    Drawn as 16-bit uniform integers, four per 64-bit draw of `generator`, in one buffer for all
    layers: several times cheaper than `bernoulli_` per layer on the CPU, which dominated the
    cost of a training step."""
    sizes = [r * c for r, c in shapes]
    n = sum(sizes)
    words = torch.randint(-(2**63), 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, generator=generator)
    u = words.view(torch.int16)[:n].to(torch.float32)  # integers, uniform on [-2^15, 2^15)
    keep_n = round((1.0 - p) * _U16)
    # 1 where u < keep_n - 2^15 (keep_n of the 2^16 values), else 0: float arithmetic on integer
    # values, because comparisons and bool tensors are slow on the CPU.
    mask = (float(keep_n - _U16 // 2) - u).clamp_(0.0, 1.0).mul_(_U16 / keep_n)
    return [m.view(shape) for m, shape in zip(torch.split(mask, sizes), shapes, strict=True)]


def dropout_mask(shape: tuple[int, int], p: float, generator: torch.Generator | None) -> torch.Tensor:
    """One mask of `dropout_masks`."""
    return dropout_masks([shape], p, generator)[0]


Masks = list[torch.Tensor] | None


class CVAE(nn.Module):
    """The CVAE of `config`. Conditions are positions in mm, shape (N, 2)."""

    omega: torch.Tensor
    center: torch.Tensor
    half_span: torch.Tensor

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config if config is not None else ModelConfig()
        widths = cfg.widths
        n_cond = cfg.cond_features
        x0, y0, x1, y1 = cfg.workspace_mm
        self.register_buffer("center", torch.tensor([(x0 + x1) / 2.0, (y0 + y1) / 2.0]))
        self.register_buffer("half_span", torch.tensor([(x1 - x0) / 2.0, (y1 - y0) / 2.0]))
        if cfg.condition_encoding == "fourier":
            gen = torch.Generator().manual_seed(cfg.fourier_seed)
            omega = torch.randn(cfg.cond_dim, cfg.fourier_features, generator=gen, dtype=torch.float64)
            self.register_buffer("omega", (omega / cfg.fourier_bandwidth_mm).float())  # rad/mm
        else:
            self.register_buffer("omega", torch.zeros(cfg.cond_dim, 0))
        self.grid: nn.Parameter | None = None
        if cfg.grid_cell_mm > 0.0:
            self.grid = nn.Parameter(torch.zeros(1, cfg.grid_channels, *cfg.grid_shape))

        enc_in = [cfg.data_dim + n_cond, *widths[:-1]]
        self.encoder = nn.ModuleList(nn.Linear(i, o) for i, o in zip(enc_in, widths, strict=True))
        self.enc_mu = nn.Linear(widths[-1], cfg.latent_dim)
        self.enc_logvar = nn.Linear(widths[-1], cfg.latent_dim)
        dec_widths = widths[::-1]
        dec_in = [cfg.latent_dim + n_cond, *dec_widths[:-1]]
        self.decoder = nn.ModuleList(nn.Linear(i, o) for i, o in zip(dec_in, dec_widths, strict=True))
        self.dec_mean = nn.Linear(dec_widths[-1], cfg.data_dim)
        self.dec_logvar = nn.Linear(dec_widths[-1], 1)
        self.dec_gate: nn.Linear | None = None
        if cfg.motion_condition and cfg.motion_coupling == "gate":
            self.dec_gate = nn.Linear(dec_widths[-1], 2 * cfg.data_dim)
        self.reset_parameters()

    # ------------------------------------------------------------------ set-up
    def linears(self) -> list[nn.Linear]:
        """Every Linear layer, encoder first, in forward order."""
        gate = [] if self.dec_gate is None else [self.dec_gate]
        return [*self.encoder, self.enc_mu, self.enc_logvar, *self.decoder, self.dec_mean, self.dec_logvar, *gate]

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """Kaiming-uniform weights with a = config.init_a; biases uniform +-1/sqrt(fan_in)."""
        for layer in self.linears():
            nn.init.kaiming_uniform_(layer.weight, a=self.config.init_a)
            bound = 1.0 / math.sqrt(layer.in_features)
            nn.init.uniform_(layer.bias, -bound, bound)
        if self.grid is not None:
            self.grid.zero_()

    # ------------------------------------------------------------------ pieces
    def encode_condition(self, c_mm: torch.Tensor) -> torch.Tensor:
        """f(c): (N, cond_width) conditions -> (N, config.cond_features). The position (mm) is
        scaled or mapped to Fourier features; a velocity (mm/s, `motion_condition`) is scaled."""
        cfg = self.config
        u = c_mm[:, :2] - self.center
        if cfg.condition_encoding == "plain":
            f = u / self.half_span
        else:
            phase = u @ self.omega
            f = torch.cat((torch.cos(phase), torch.sin(phase)), dim=1)
        if self.grid is not None:
            f = torch.cat((f, self.grid_features(c_mm[:, :2])), dim=1)
        if cfg.motion_condition:
            f = torch.cat((f, c_mm[:, 2:4] / cfg.motion_scale_mm_s), dim=1)
        return f

    def grid_features(self, p_mm: torch.Tensor) -> torch.Tensor:
        """(N, grid_channels): the feature grid read bilinearly at positions (N, 2) in mm, clamped
        to the grid's edge outside it."""
        assert self.grid is not None
        rows, cols = self.config.grid_shape
        cell = self.config.grid_cell_mm
        lo = self.center - self.half_span
        span = torch.tensor([(cols - 1) * cell, (rows - 1) * cell], dtype=p_mm.dtype)
        g = 2.0 * (p_mm - lo) / span - 1.0  # node 0 at -1, the last node at +1 (align_corners)
        out = F.grid_sample(self.grid, g.view(1, -1, 1, 2), mode="bilinear", padding_mode="border",
                            align_corners=True)
        return out.view(self.config.grid_channels, -1).t()

    def _masks(self, rows: int, widths: tuple[int, ...], generator: torch.Generator | None) -> Masks:
        if not self.training or self.config.dropout == 0.0:
            return None
        return dropout_masks([(rows, w) for w in widths], self.config.dropout, generator)

    def encode(self, x: torch.Tensor, c_mm: torch.Tensor, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """q(z | x, c): (mu, logvar_z), each (N, latent_dim)."""
        masks = self._masks(x.shape[0], self.config.widths, generator)
        return self._encode(x, self.encode_condition(c_mm), masks)

    def _encode(self, x: torch.Tensor, fc: torch.Tensor, masks: Masks) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.cat((x, fc), dim=1)
        slope = self.config.leaky_slope
        for i, layer in enumerate(self.encoder):
            h = F.leaky_relu(layer(h), slope)
            if masks is not None:
                h = h * masks[i]
        return self.enc_mu(h), self.enc_logvar(h)

    def decode(self, z: torch.Tensor, c_mm: torch.Tensor, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """p(x | z, c): (mean (N, data_dim) in (0, 1), logvar (N, 1) = log sigma^2)."""
        masks = self._masks(z.shape[0], self.config.widths[::-1], generator)
        return self._decode(z, self.encode_condition(c_mm), masks)

    def _decode(self, z: torch.Tensor, fc: torch.Tensor, masks: Masks) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.cat((z, fc), dim=1)
        slope = self.config.leaky_slope
        for i, layer in enumerate(self.decoder):
            h = F.leaky_relu(layer(h), slope)
            if masks is not None:
                h = h * masks[i]
        pre = self.dec_mean(h)
        if self.dec_gate is not None:  # B_x(h) v_x + B_y(h) v_y, v the scaled velocity (fc's last two)
            gains = self.dec_gate(h).view(h.shape[0], 2, -1)
            pre = pre + (gains * fc[:, -2:, None]).sum(dim=1)
        mean = torch.sigmoid(pre)
        logvar = soft_bound(self.dec_logvar(h), self.config.logvar_min, self.config.logvar_max)
        return mean, logvar

    @staticmethod
    def reparameterize(mu: torch.Tensor, logvar_z: torch.Tensor,
                       generator: torch.Generator | None = None) -> torch.Tensor:
        """z = mu + std * eps with std = exp(0.5 * logvar_z), eps ~ N(0, I)."""
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        return mu + torch.exp(0.5 * logvar_z) * eps

    def forward(self, x: torch.Tensor, c_mm: torch.Tensor, generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(mean, logvar, mu, logvar_z) for data `x` (N, data_dim) at positions `c_mm` (N, 2)."""
        widths = self.config.widths
        masks = self._masks(x.shape[0], widths + widths[::-1], generator)
        fc = self.encode_condition(c_mm)
        mu, logvar_z = self._encode(x, fc, masks[: len(widths)] if masks else None)
        z = self.reparameterize(mu, logvar_z, generator)
        mean, logvar = self._decode(z, fc, masks[len(widths):] if masks else None)
        return mean, logvar, mu, logvar_z

    def loss(self, x: torch.Tensor, c_mm: torch.Tensor, generator: torch.Generator | None = None
             ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(loss, nll, kl), each averaged over the batch (see the module docstring)."""
        mean, logvar, mu, logvar_z = self(x, c_mm, generator)
        per = gaussian_nll(x, mean, logvar)
        kl = kl_to_standard_normal(mu, logvar_z).mean()
        fit = beta_weighted(per, logvar, self.config.nll_beta)
        return fit + self.config.kl_weight * kl, per.mean(), kl

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def gaussian_nll(x: torch.Tensor, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """-log N(x; mean, sigma^2 I) per row, sigma^2 = exp(logvar) with logvar (N, 1) or (N, D)."""
    d = x.shape[1]
    sq = (x - mean).square()
    if logvar.shape[1] == 1:
        return 0.5 * (sq.sum(dim=1) * torch.exp(-logvar[:, 0]) + d * (logvar[:, 0] + LOG_2PI))
    return 0.5 * (sq * torch.exp(-logvar) + logvar + LOG_2PI).sum(dim=1)


def beta_weighted(nll: torch.Tensor, logvar: torch.Tensor, beta: float) -> torch.Tensor:
    """The batch's NLL (per row) averaged with weights sigma^(2 beta), held constant in the
    gradient and normalised to sum 1 (beta-NLL); beta = 0 is the plain mean."""
    if not beta:
        return nll.mean()
    w = torch.exp(beta * logvar.detach().mean(dim=1))
    return (w * nll).sum() / w.sum()


def kl_to_standard_normal(mu: torch.Tensor, logvar_z: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, diag exp(logvar_z)) || N(0, I)) per row."""
    return 0.5 * (mu.square() + torch.exp(logvar_z) - 1.0 - logvar_z).sum(dim=1)


def as_tensor(a: np.ndarray | torch.Tensor) -> torch.Tensor:
    """A float32 CPU tensor view/copy of `a`."""
    if isinstance(a, torch.Tensor):
        return a.detach().to(dtype=torch.float32)
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
