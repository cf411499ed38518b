"""Sensor-noise amplification in the cluster-space estimate (paper Sec. VIII-B, ref. [40]).

The estimate of the cluster pose is ``C_hat = KIN(R_hat)``, with ``R_hat`` the robot poses
measured in robot space (GPS position per axis, compass heading). Near a singular shape the
forward kinematics is steep, so robot-space noise is amplified in cluster space. Two ways to
quantify it at a cluster pose ``C``:

* first order: ``Sigma_C = J Sigma_R J^T`` with ``J = dC/dR`` at ``R = INVKIN(C)``;
* Monte Carlo: draw ``R + w``, ``w ~ N(0, Sigma_R)``, evaluate ``KIN`` and take the sample
  covariance of ``KIN(R + w) - C`` (angles wrapped), from a seeded generator.

Away from singularities the two agree (the test suite checks it within a few percent); near
them the first-order value overstates or understates the spread, and the Monte Carlo one is
what the controller sees. :func:`noise_map` evaluates both over a grid of two shape variables
and :func:`save_noise_map` writes a heat map (PNG), a table (CSV) and the same data as JSON.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clusterspace.base import SingularConfigurationError, wrap_angle
from clusterspace.kinematics.cluster import Cluster

__all__ = [
    "Axis",
    "NoiseMap",
    "cluster_covariance_first_order",
    "cluster_covariance_monte_carlo",
    "mc_log_std_error",
    "noise_dominated",
    "noise_map",
    "noise_map_figure",
    "robot_covariance",
    "save_noise_map",
]


def robot_covariance(cluster: Cluster, gps_sigma: float, compass_sigma: float) -> NDArray:
    """Robot-space measurement covariance ``Sigma_R`` (diagonal, per-robot blocks).

    Parameters
    ----------
    cluster : Cluster
        Planar cluster (robot blocks ``x, y, theta``).
    gps_sigma : float
        GPS standard deviation per axis, m (the paper's 0.95 m CEP is 0.81 m per axis).
    compass_sigma : float
        Compass standard deviation, rad.

    Returns
    -------
    ndarray, shape (N, N)
    """
    if not (gps_sigma >= 0 and math.isfinite(gps_sigma)):
        raise ValueError(f"gps_sigma: expected a finite value >= 0, got {gps_sigma!r}")
    if not (compass_sigma >= 0 and math.isfinite(compass_sigma)):
        raise ValueError(f"compass_sigma: expected a finite value >= 0, got {compass_sigma!r}")
    var = np.where(cluster.robot_angle_mask, compass_sigma**2, gps_sigma**2)
    return np.diag(var.astype(float))


def cluster_covariance_first_order(cluster: Cluster, C: ArrayLike, Sigma_R: ArrayLike) -> NDArray:
    """First-order cluster-space covariance ``J Sigma_R J^T`` at cluster pose(s) ``C``.

    Parameters
    ----------
    cluster : Cluster
    C : array_like, shape (..., N)
        Cluster pose(s).
    Sigma_R : array_like, shape (N, N)
        Robot-space measurement covariance.

    Returns
    -------
    ndarray, shape (..., N, N)
        ``inf`` entries where the pose is singular (J undefined).
    """
    C = np.asarray(C, dtype=float)
    S = np.asarray(Sigma_R, dtype=float)
    try:
        J = cluster.jacobian(cluster.inverse(C))
    except SingularConfigurationError:
        if C.ndim == 1:
            return np.full((cluster.size, cluster.size), np.inf)
        out = np.empty((*C.shape[:-1], cluster.size, cluster.size))
        for idx in np.ndindex(C.shape[:-1]):
            out[idx] = cluster_covariance_first_order(cluster, C[idx], S)
        return out
    return J @ S @ np.swapaxes(J, -1, -2)


def cluster_covariance_monte_carlo(
    cluster: Cluster,
    C: ArrayLike,
    Sigma_R: ArrayLike,
    samples: int = 4000,
    rng: np.random.Generator | int | None = 0,
) -> NDArray:
    """Sample covariance of ``KIN(R + w) - C`` with ``w ~ N(0, Sigma_R)``, ``R = INVKIN(C)``.

    Angle differences are wrapped to (-pi, pi] before the covariance, so the result is the
    spread the estimator actually shows. Samples on which ``KIN`` is undefined (exactly
    singular draws, probability zero) are dropped.

    Parameters
    ----------
    cluster : Cluster
    C : array_like, shape (N,)
        One cluster pose.
    Sigma_R : array_like, shape (N, N)
    samples : int
        Number of draws.
    rng : numpy.random.Generator or int or None
        Generator, or a seed for one (deterministic by default).

    Returns
    -------
    ndarray, shape (N, N)
    """
    if samples < 2:
        raise ValueError(f"samples: expected at least 2, got {samples}")
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    C = np.asarray(C, dtype=float)
    R = cluster.inverse(C)
    L = np.linalg.cholesky(np.asarray(Sigma_R, dtype=float) + 1e-300 * np.eye(cluster.size))
    W = rng.standard_normal((samples, cluster.size)) @ L.T
    try:
        Cs = cluster.forward(R + W)
    except SingularConfigurationError as exc:
        keep = np.ones(samples, dtype=bool)
        keep[[i[0] for i in exc.indices]] = False
        Cs = cluster.forward((R + W)[keep])
    dC = Cs - C
    mask = cluster.angle_mask
    dC[:, mask] = wrap_angle(dC[:, mask])
    # Deviations from the true value (not the sample mean): bias counts as error too.
    return dC.T @ dC / dC.shape[0]


@dataclass(frozen=True)
class Axis:
    """One axis of a shape-space grid.

    ``name`` is a cluster variable (``"beta"``) or a ratio ``"q/p"``, meaning the numerator
    variable is set to ``value * denominator`` (the denominator keeps its base value).
    Angles are given in radians here (the command line takes degrees).
    """

    name: str
    lo: float
    hi: float
    num: int

    def values(self) -> NDArray:
        if self.num < 1:
            raise ValueError(f"axis {self.name}: expected at least 1 point, got {self.num}")
        return np.linspace(self.lo, self.hi, self.num)

    def apply(self, cluster: Cluster, C: NDArray, value: float) -> None:
        if "/" in self.name:
            num, den = self.name.split("/", 1)
            C[..., cluster.index(num)] = value * C[..., cluster.index(den)]
        else:
            C[..., cluster.index(self.name)] = value

    def is_angle(self, cluster: Cluster) -> bool:
        if "/" in self.name:
            return False
        return bool(cluster.angle_mask[cluster.index(self.name)])

    @classmethod
    def parse(cls, spec: str, cluster: Cluster) -> Axis:
        """Parse ``NAME:LO:HI:NUM``; angles in degrees."""
        parts = spec.split(":")
        if len(parts) != 4:
            raise ValueError(f"axis: expected NAME:LO:HI:NUM, got {spec!r}")
        name = parts[0]
        for part in name.split("/"):
            cluster.index(part)  # raises ValueError naming the variable
        try:
            lo, hi, num = float(parts[1]), float(parts[2]), int(parts[3])
        except ValueError:
            raise ValueError(f"axis {name}: expected numbers LO:HI:NUM, got {spec!r}") from None
        ax = cls(name, lo, hi, num)
        if ax.is_angle(cluster):
            ax = cls(name, math.radians(lo), math.radians(hi), num)
        return ax


@dataclass
class NoiseMap:
    """Noise amplification over a grid of two shape variables.

    ``std_first_order`` and ``std_monte_carlo`` have shape ``(ny, nx, N)``: the standard
    deviation of every cluster variable's estimate at each grid point (SI units);
    ``condition`` is ``cond(J^-1)`` there.
    """

    cluster: str
    cluster_vars: tuple[str, ...]
    units: tuple[str, ...]
    kinds: tuple[str, ...]
    x: Axis
    y: Axis
    x_values: NDArray
    y_values: NDArray
    base: NDArray
    gps_sigma: float
    compass_sigma: float
    samples: int
    seed: int
    condition: NDArray
    std_first_order: NDArray
    std_monte_carlo: NDArray
    meta: dict = field(default_factory=dict)

    def rows(self) -> list[dict]:
        """One row per grid point: axes, condition, per-variable std (linear and MC)."""
        out = []
        for j, yv in enumerate(self.y_values):
            for i, xv in enumerate(self.x_values):
                row = {
                    self.x.name: _display(self.x, xv, self.cluster_vars, self.units),
                    self.y.name: _display(self.y, yv, self.cluster_vars, self.units),
                    "condition": float(self.condition[j, i]),
                }
                for k, v in enumerate(self.cluster_vars):
                    row[f"{v}_std_lin"] = float(self.std_first_order[j, i, k])
                    row[f"{v}_std_mc"] = float(self.std_monte_carlo[j, i, k])
                out.append(row)
        return out


def _display(axis: Axis, value: float, names: Sequence[str], units: Sequence[str]) -> float:
    if "/" not in axis.name and units[list(names).index(axis.name)] == "rad":
        return math.degrees(value)
    return float(value)


def noise_map(
    cluster: Cluster,
    x: Axis,
    y: Axis,
    base: ArrayLike | Mapping[str, float] | None = None,
    *,
    gps_sigma: float = 0.81,
    compass_sigma: float = math.radians(5.0),
    samples: int = 2000,
    seed: int = 0,
) -> NoiseMap:
    """Evaluate first-order and Monte Carlo noise amplification over a 2-D shape grid.

    Parameters
    ----------
    cluster : Cluster
    x, y : Axis
        Grid axes (cluster variables or ratios such as ``"q/p"``).
    base : array_like or mapping, optional
        Cluster pose the grid varies from (full vector, or a mapping of variable values over
        a default base). Default for ``triangle3``: p = q = 10 m, beta = 90 deg, at the origin.
    gps_sigma, compass_sigma : float
        Robot-space noise: m per GPS axis, rad for the compass.
    samples : int
        Monte Carlo draws per grid point.
    seed : int
        Seed of the generator (one generator for the whole map: deterministic).

    Returns
    -------
    NoiseMap
    """
    C0 = default_base(cluster)
    if isinstance(base, Mapping):
        for k, v in base.items():
            C0[cluster.index(k)] = float(v)
    elif base is not None:
        C0 = np.asarray(base, dtype=float).copy()
    S = robot_covariance(cluster, gps_sigma, compass_sigma)
    rng = np.random.default_rng(seed)
    xs, ys = x.values(), y.values()
    N = cluster.size
    cond = np.empty((len(ys), len(xs)))
    lin = np.empty((len(ys), len(xs), N))
    mc = np.empty((len(ys), len(xs), N))
    for j, yv in enumerate(ys):
        for i, xv in enumerate(xs):
            C = C0.copy()
            y.apply(cluster, C, yv)
            x.apply(cluster, C, xv)
            cond[j, i] = cluster.condition(C)
            lin[j, i] = np.sqrt(np.diagonal(cluster_covariance_first_order(cluster, C, S)))
            try:
                mc[j, i] = np.sqrt(np.diagonal(
                    cluster_covariance_monte_carlo(cluster, C, S, samples, rng)))
            except SingularConfigurationError:
                mc[j, i] = np.inf
    return NoiseMap(
        cluster.name, cluster.cluster_vars, cluster.units, cluster.kinds, x, y, xs, ys, C0,
        gps_sigma, compass_sigma, samples, seed, cond, lin, mc,
    )


def default_base(cluster: Cluster) -> NDArray:
    """A regular, non-singular cluster pose to vary the grid from."""
    C = np.zeros(cluster.size)
    defaults = {"p": 10.0, "q": 10.0, "beta": math.pi / 2, "d": 5.0, "o": 10.0, "r": 0.0}
    if cluster.name == "cross4":
        defaults.update(q=0.0)
    if cluster.name == "triangle3_skew":
        defaults.update(d=5.0, xi=0.0)
    if cluster.name == "line3":
        defaults.update(L=10.0, a=0.0, b=2.0)
    for k, v in defaults.items():
        if k in cluster.cluster_vars:
            C[cluster.index(k)] = v
    if cluster.name == "planar":
        R = np.zeros(cluster.size)
        ang = 2 * np.pi * np.arange(cluster.n) / cluster.n
        R[0::3], R[1::3] = 5 * np.cos(ang), 5 * np.sin(ang)
        C = cluster.forward(R)
    return C


def default_axes(cluster: Cluster) -> tuple[Axis, Axis]:
    """The grid the command line uses without ``--x``/``--y`` (beta and q/p for triangle3)."""
    if cluster.name == "triangle3":
        return Axis("beta", math.radians(5), math.radians(179), 30), Axis("q/p", 0.2, 2.0, 19)
    if cluster.name == "triangle3_skew":
        # |xi| < beta / 2 keeps every grid point a proper triangle
        return Axis("beta", math.radians(40), math.radians(175), 28), Axis("xi", -0.3, 0.3, 13)
    if cluster.name == "line3":
        return Axis("L", 2.0, 12.0, 21), Axis("b", -3.0, 3.0, 13)
    if cluster.name == "line2":
        return Axis("d", 0.25, 10.0, 30), Axis("phi1", -math.pi, math.pi, 9)
    if cluster.name == "cross4":
        return Axis("beta", math.radians(10), math.radians(170), 30), Axis("q", -4.0, 4.0, 17)
    shape = [v for v, k in zip(cluster.cluster_vars, cluster.kinds, strict=True) if k == "shape"]
    if len(shape) < 2:
        raise ValueError(f"{cluster.name}: give --x and --y (no default grid)")
    return Axis(shape[0], 1.0, 10.0, 20), Axis(shape[1], -5.0, 5.0, 21)


def _axis_label(axis: Axis, nm: NoiseMap) -> str:
    if "/" in axis.name:
        return axis.name
    unit = nm.units[nm.cluster_vars.index(axis.name)]
    return f"{axis.name} [{'deg' if unit == 'rad' else unit}]"


def save_noise_map(nm: NoiseMap, out_dir: str | Path, variables: Sequence[str] | None = None
                   ) -> dict[str, Path]:
    """Write ``noise_map.png`` (heat maps), ``noise_map.csv`` and ``noise_map.json``.

    The heat maps show, per chosen variable, the Monte Carlo standard deviation of its
    estimate (m or deg, log colour scale) and, last, ``log10 cond(J^-1)`` and the worst ratio
    MC / first order. Cells where Monte Carlo noise dominates are hatched
    (:func:`noise_dominated`; in the last panel: first order and MC agree within MC error);
    a map flat within MC error is drawn in one colour; no colour range is narrower than MC
    noise alone could fill; a clipped colour range gets an arrow on its colour bar and its
    worst cell is marked and printed.

    Returns
    -------
    dict
        Paths written, keyed ``png``, ``csv``, ``json``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = nm.rows()
    paths = {"csv": out / "noise_map.csv", "json": out / "noise_map.json",
             "png": out / "noise_map.png"}
    with paths["csv"].open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summary = {
        "cluster": nm.cluster,
        "x": {"name": nm.x.name, "values": [_display(nm.x, v, nm.cluster_vars, nm.units)
                                             for v in nm.x_values]},
        "y": {"name": nm.y.name, "values": [_display(nm.y, v, nm.cluster_vars, nm.units)
                                             for v in nm.y_values]},
        "base": dict(zip(nm.cluster_vars, nm.base.tolist(), strict=True)),
        "gps_sigma_m": nm.gps_sigma,
        "compass_sigma_rad": nm.compass_sigma,
        "samples": nm.samples,
        "seed": nm.seed,
        "units": "std in SI (m, rad); angle axes in deg",
        "rows": rows,
    }
    paths["json"].write_text(json.dumps(summary, indent=1, allow_nan=True))

    import matplotlib.pyplot as plt

    fig = noise_map_figure(nm, variables)
    fig.savefig(paths["png"], dpi=110)
    plt.close(fig)
    return paths


def mc_log_std_error(samples: int) -> float:
    """Standard error of ``ln s`` for a Monte Carlo standard deviation ``s`` from ``samples``
    draws (deviations from the true value): ``Var(s^2) = 2 sigma^4 / N`` gives
    ``SE(s) = sigma / sqrt(2 N)``, so ``SE(ln s) = 1 / sqrt(2 N)``."""
    return 1.0 / math.sqrt(2.0 * samples)


def noise_dominated(log_std: NDArray, samples: int, level: float = 0.05
                    ) -> tuple[NDArray, bool]:
    """Where a Monte Carlo std map shows only Monte Carlo noise.

    Parameters
    ----------
    log_std : ndarray, shape (ny, nx)
        ``ln`` of the Monte Carlo standard deviations (non-finite cells are ignored).
    samples : int
        Draws per cell.
    level : float
        Test level.

    Returns
    -------
    cells : ndarray of bool, shape (ny, nx)
        Cells whose differences from their 4 neighbours are within Monte Carlo error: the
        sum of squared differences over ``2 SE^2`` is below the ``1 - level`` quantile of
        chi-square with one degree of freedom per neighbour (each difference of two
        independent estimates has variance ``2 SE^2``, ``SE`` from
        :func:`mc_log_std_error`). Every cell when the whole map is flat.
    flat : bool
        The whole map is consistent with one constant value: the spread of ``ln s`` around
        its mean, over ``SE^2``, is below the ``1 - level`` chi-square quantile (``M - 1``
        degrees of freedom for ``M`` cells).
    """
    from scipy.stats import chi2

    se = mc_log_std_error(samples)
    L = np.where(np.isfinite(log_std), log_std, np.nan)
    ok = np.isfinite(L)
    m = int(ok.sum())
    flat = False
    if m >= 2:
        x = ((L[ok] - L[ok].mean()) ** 2).sum() / se**2
        flat = bool(x <= chi2.ppf(1 - level, m - 1))
    ss = np.zeros_like(L)
    cnt = np.zeros(L.shape, dtype=int)
    for axis in (0, 1):
        for shift in (1, -1):
            nb = np.roll(L, shift, axis=axis)
            edge = np.zeros(L.shape, dtype=bool)
            if axis == 0:
                edge[0 if shift == 1 else -1, :] = True
            else:
                edge[:, 0 if shift == 1 else -1] = True
            d = np.where(edge | ~np.isfinite(nb), np.nan, L - nb)
            use = np.isfinite(d)
            ss[use] += d[use] ** 2
            cnt[use] += 1
    with np.errstate(invalid="ignore"):
        cells = ok & (cnt > 0) & (ss / (2 * se**2) <= chi2.ppf(1 - level, np.maximum(cnt, 1)))
    if flat:
        cells = ok.copy()
    return cells, flat


def _edges(v: Sequence[float]) -> NDArray:
    v = np.asarray(v, dtype=float)
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.r_[v[0] - (mid[0] - v[0]), mid, v[-1] + (v[-1] - mid[-1])]


def _hatch(ax, xe: NDArray, ye: NDArray, mask: NDArray) -> None:
    """Hatch the cells of ``mask`` (the marking for 'Monte Carlo noise dominates here')."""
    if not mask.any():
        return
    ax.pcolor(xe, ye, np.ma.masked_where(~mask, np.zeros(mask.shape)), hatch="//",
              facecolor="none", edgecolor="0.85", linewidth=0.0, zorder=2)


def _plain_log_ticks(cb, lo: float, hi: float) -> None:
    """Plain numbers (not 1.2x10^0) on a log colour bar spanning less than a decade."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    if hi / lo < 10:
        cb.ax.yaxis.set_major_locator(LogLocator(subs=np.arange(1, 10) / 1.0, numticks=12))
        cb.ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.3g}"))
        cb.ax.yaxis.set_minor_formatter(NullFormatter())


def noise_map_figure(nm: NoiseMap, variables: Sequence[str] | None = None):
    """The heat maps of ``noise_map.png`` (a matplotlib Figure); see :func:`save_noise_map`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.colors import LogNorm, Normalize
    from scipy.stats import norm as normal

    if variables is None:
        variables = [v for v, k in zip(nm.cluster_vars, nm.kinds, strict=True)
                     if k in ("orientation", "shape")]
    panels = len(variables) + 2
    cols = min(3, panels)
    rows_n = math.ceil(panels / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4.9 * cols, 3.9 * rows_n + 0.9),
                             squeeze=False, layout="constrained")
    xv = [_display(nm.x, v, nm.cluster_vars, nm.units) for v in nm.x_values]
    yv = [_display(nm.y, v, nm.cluster_vars, nm.units) for v in nm.y_values]
    xe, ye = _edges(xv), _edges(yv)
    flat_axes = axes.ravel()
    se = mc_log_std_error(nm.samples)
    cells = nm.std_monte_carlo.shape[0] * nm.std_monte_carlo.shape[1]
    # the widest spread pure Monte Carlo noise gives over the map (two-sided 5 %, Bonferroni)
    z_map = float(normal.isf(0.025 / max(cells, 1)))

    def clip_note(ax, data, lo, hi, fmt) -> str:
        over, under = np.isposinf(data) | (data > hi), data < lo
        if over.any():
            j, i = np.unravel_index(np.argmax(np.where(np.isnan(data), -np.inf, data)),
                                    data.shape)
            ax.plot(xv[i], yv[j], "x", color="cyan", ms=7, mew=1.6, zorder=4)
            ax.annotate(f"worst {fmt(data[j, i])}", (xv[i], yv[j]), xytext=(-6, 8),
                        textcoords="offset points", ha="right", fontsize=7, color="k",
                        bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.85},
                        zorder=5)
        return {(False, False): "neither", (True, False): "max", (False, True): "min",
                (True, True): "both"}[(bool(over.any()), bool(under.any()))]

    for ax, var in zip(flat_axes, variables, strict=False):
        k = nm.cluster_vars.index(var)
        data = nm.std_monte_carlo[:, :, k].copy()
        unit = "deg" if nm.units[k] == "rad" else nm.units[k]
        if nm.units[k] == "rad":
            data = np.degrees(data)
        fin = data[np.isfinite(data) & (data > 0)]
        if len(fin) == 0:
            ax.set_title(f"{var}: no finite Monte Carlo std")
            continue
        lo, hi = float(fin.min()), float(fin.max())
        lo_d, hi_d = lo, hi
        # never a colour range narrower than Monte Carlo noise could fill on its own
        centre = float(np.exp(np.log(fin).mean()))
        half = 2 * z_map * se
        lo, hi = min(lo, centre * math.exp(-half)), max(hi, centre * math.exp(half))
        mask, flat = noise_dominated(np.log(np.where(data > 0, data, np.nan)), nm.samples)
        # a map flat within MC error is drawn flat: its cell-to-cell colours would be noise
        shown = np.where(np.isfinite(data), centre if flat else data, np.inf)
        im = ax.pcolormesh(xv, yv, shown, shading="nearest",
                           cmap=colormaps["magma"].with_extremes(over="cyan"),
                           norm=LogNorm(lo, hi))
        _hatch(ax, xe, ye, mask)
        ext = clip_note(ax, data, lo, hi, lambda v, u=unit: f"{v:.3g} {u}")
        cb = fig.colorbar(im, ax=ax, extend=ext, label=f"std({var}) [{unit}], log scale")
        _plain_log_ticks(cb, lo, hi)
        title = f"{var}: Monte Carlo std"
        if flat:
            title += (f"\nflat within MC error: {centre:.3g} {unit} everywhere "
                      f"(cells {lo_d:.3g}-{hi_d:.3g})")
        ax.set_title(title, fontsize=10)
    ax = flat_axes[len(variables)]
    lc = np.log10(nm.condition)
    fin = lc[np.isfinite(lc)]
    lo, hi = (float(fin.min()), float(fin.max())) if len(fin) else (0.0, 1.0)
    im = ax.pcolormesh(xv, yv, np.where(np.isfinite(lc), lc, np.inf), shading="nearest",
                       cmap=colormaps["viridis"].with_extremes(over="red"),
                       norm=Normalize(lo, hi))
    ext = clip_note(ax, lc, lo, hi, lambda v: "cond = inf" if not np.isfinite(v)
                    else f"cond {10**v:.3g}")
    fig.colorbar(im, ax=ax, extend=ext, label="log10 cond(J^-1)")
    ax.set_title("conditioning", fontsize=10)
    ax = flat_axes[len(variables) + 1]
    with np.errstate(all="ignore"):
        lnr = np.abs(np.log(nm.std_monte_carlo / nm.std_first_order))
        worst = np.exp(np.nanmax(np.where(np.isfinite(lnr), lnr, np.nan), axis=-1))
        worst = np.where(np.isinf(lnr).any(axis=-1), np.inf, worst)
    im = ax.pcolormesh(xv, yv, worst, shading="nearest",
                       cmap=colormaps["coolwarm"].with_extremes(over="black"), vmin=1.0,
                       vmax=2.0)
    # first order and Monte Carlo agree within MC error for every variable (Bonferroni)
    z_var = float(normal.isf(0.025 / nm.std_monte_carlo.shape[-1]))
    with np.errstate(invalid="ignore"):
        agree = np.all(np.where(np.isnan(lnr), 0.0, lnr) <= z_var * se, axis=-1)
    _hatch(ax, xe, ye, agree)
    ext = clip_note(ax, worst, 1.0, 2.0, lambda v: f"{v:.3g}")
    fig.colorbar(im, ax=ax, extend=ext, label="worst max(MC/lin, lin/MC)")
    ax.set_title("first order vs Monte Carlo", fontsize=10)
    for ax in flat_axes[:panels]:
        ax.set_xlabel(_axis_label(nm.x, nm))
        ax.set_ylabel(_axis_label(nm.y, nm))
    for ax in flat_axes[panels:]:
        ax.set_visible(False)
    fig.suptitle(f"{nm.cluster}: cluster-space estimate noise (GPS sigma {nm.gps_sigma:g} m, "
                 f"compass sigma {math.degrees(nm.compass_sigma):g} deg, {nm.samples} draws)")
    fig.supxlabel(
             "Hatched: Monte Carlo noise dominates. Std panels: the cell differs from its "
             f"neighbours by no more than MC error (SE(std)/std = 1/sqrt(2N) = {100 * se:.1f}%"
             "); no colour range is narrower than MC noise alone could fill.\n"
             "Last panel: first order and MC agree within MC error. An arrow on a colour bar:"
             " values beyond its range, the worst one marked x and printed.", fontsize=8)
    return fig
