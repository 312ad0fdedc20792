"""Figures of a closed-loop tracking run (headless)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sphererobot.plotting import plot_rail_positions  # noqa: E402

from .tracking import TrackingResult  # noqa: E402

__all__ = ["save_tracking_figures"]


def _path(ax, r: TrackingResult) -> None:
    ax.plot(r.reference[:, 0], r.reference[:, 1], "k--", lw=1, label="reference")
    ax.plot(r.position[:, 0], r.position[:, 1], lw=1.5, label="robot")
    ax.plot(*r.position[0], "go", ms=5, label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Path ({r.path}, {r.scheme})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)


def _error(ax, r: TrackingResult) -> None:
    m = r.metrics()
    ax.plot(r.t, 1e3 * r.tracking_error)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tracking error [mm]")
    ax.set_title(f"Tracking error (RMS {1e3 * m['rms_tracking_error_m']:.1f} mm, "
                 f"max {1e3 * m['max_tracking_error_m']:.1f} mm)")
    ax.grid(True, alpha=0.3)


def _torques(ax, r: TrackingResult) -> None:
    tl = r.settings.get("torque_limit")
    for i in range(r.tau.shape[1]):
        ax.step(r.t[:-1], r.tau[:, i], where="post", lw=1, label=f"tau{i + 1}")
    if tl:
        for v in (-tl, tl):
            ax.axhline(v, color="k", ls=":", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("motor torque [N m]")
    ax.set_title("Applied torques")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, ncol=4)


def _masses(ax, r: TrackingResult) -> None:
    d = r.x[:, [r.state_names.index(f"d{i + 1}") for i in range(4)]]
    plot_rail_positions(ax, r.t, d, rail_min=r.plant_params.get("rail_min"),
                        rail_max=r.plant_params.get("rail_max"), title="Mass positions (plant)")


def _timing(ax, r: TrackingResult) -> None:
    m = r.metrics()
    ax.plot(r.t[:-1], 1e3 * r.step_time, ".", ms=2)
    failed = ~r.success
    if failed.any():
        ax.plot(r.t[:-1][failed], 1e3 * r.step_time[failed], "rx", label="failed step")
        ax.legend(fontsize=8)
    ax.axhline(1e3 * m["step_time_median_s"], color="k", lw=0.8, ls="--")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("solve time [ms]")
    ax.set_title(f"Controller time per step (median {1e3 * m['step_time_median_s']:.2f} ms, "
                 f"failures {m['solver_failures']})")
    ax.grid(True, alpha=0.3)


def save_tracking_figures(result: TrackingResult, out: str | Path) -> list[Path]:
    """Write ``mpc.png`` (all panels) and one PNG per panel into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    panels = (("path", _path), ("error", _error), ("torques", _torques),
              ("masses", _masses), ("step_time", _timing))
    written = []
    fig, axes = plt.subplots(2, 3, figsize=(16, 9))
    for (name, fn), ax in zip(panels, axes.ravel()):
        fn(ax, result)
    axes.ravel()[-1].axis("off")
    fig.tight_layout()
    fig.savefig(out / "mpc.png", dpi=100)
    plt.close(fig)
    written.append(out / "mpc.png")
    for name, fn in panels:
        fig, ax = plt.subplots(figsize=(6, 5 if name == "path" else 3.5))
        fn(ax, result)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=110)
        plt.close(fig)
        written.append(out / f"{name}.png")
    return written

