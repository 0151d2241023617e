"""PNG figures laid out like figures 1-8 of the paper (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dbc.node.runtime import atomic_output  # noqa: E402
from ecu.slip_table import SlipTable  # noqa: E402
from tools.loop.closed_loop import LoopResult  # noqa: E402
from vehicle_sim.tyre import pseudo_static_mu  # noqa: E402


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    with atomic_output(path) as tmp:  # a killed or failed run leaves the old figure or the new one, whole
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def mu_slip(out: Path) -> list[Path]:
    s = np.linspace(0.0, 1.0, 501)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(s, pseudo_static_mu(s, 13.41, 1.0))
    ax.set(xlabel="Longitudinal slip s", ylabel="mu", title="Figure 1: pseudo-static model, v = 13.41 m/s, theta = 1")
    ax.grid(True)
    paths = [_save(fig, out / "fig1_mu_slip.png")]
    fig, ax = plt.subplots(figsize=(6, 4))
    for th in (1.0, 1.5, 2.0, 2.5, 4.0):
        ax.plot(s, pseudo_static_mu(s, 13.41, th), label=f"theta = {th:g}")
    ax.set(xlabel="Longitudinal slip s", ylabel="mu", title="Figure 2: v = 13.41 m/s, theta from 1 to 4")
    ax.legend()
    ax.grid(True)
    paths.append(_save(fig, out / "fig2_mu_slip_theta.png"))
    return paths


def optimal_slip(table: SlipTable, out: Path) -> Path:
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    V, T = np.meshgrid(table.v, table.theta, indexing="ij")
    ax.plot_surface(V, T, table.values, cmap="viridis")
    ax.set(xlabel="Velocity v m/s", ylabel="theta", zlabel="Optimal slip", title="Figure 3: optimal slip s_hat")
    return _save(fig, out / "fig3_optimal_slip.png")


def plant_states(res: LoopResult, r: float, out: Path, name: str, title: str, estimates: bool) -> Path:
    fig, axs = plt.subplots(2, 3, figsize=(11, 6))
    panels = [
        ("Internal friction state z", res.x[:, 0], res.x_hat[:, 0]),
        ("Velocity v (m/s)", res.x[:, 1], res.x_hat[:, 1]),
        ("Angular velocity w (rad/s)", res.omega, (res.x_hat[:, 1] + res.x_hat[:, 2]) / r),
        ("Relative velocity vr (m/s)", -res.x[:, 2], -res.x_hat[:, 2]),
        ("theta", res.theta, res.theta_hat),
        ("Estimated sliding surface sigma" if estimates else "Sliding surface sigma", res.sigma, None),
    ]
    for ax, (label, truth, est) in zip(axs.flat, panels):
        if estimates and est is not None:
            ax.plot(res.t, truth, ":", label="plant")
            ax.plot(res.t, est, "-", label="estimate")
        else:
            ax.plot(res.t, truth)
        ax.set(title=label, xlabel="Time (seconds)")
        ax.grid(True)
    if estimates:
        axs.flat[0].legend()
    fig.suptitle(title)
    return _save(fig, out / name)


def _time_plot(t: np.ndarray, y: np.ndarray, title: str, height: float, path: Path) -> Path:
    """One quantity over time [s], ``height`` inches tall."""
    fig, ax = plt.subplots(figsize=(8, height))
    ax.plot(t, y)
    ax.set(title=title, xlabel="Time (seconds)")
    ax.grid(True)
    return _save(fig, path)


def brake_pressure(res: LoopResult, out: Path) -> Path:
    return _time_plot(res.t, res.pb, "Figure 5: brake input Pb (Pa)", 3.5, out / "fig5_brake_pressure.png")


def estimation_errors(res: LoopResult, out: Path) -> Path:
    fig, axs = plt.subplots(2, 2, figsize=(9, 6))
    panels = [
        ("Error in friction state z", res.x[:, 0] - res.x_hat[:, 0]),
        ("Error in velocity v (m/s)", res.x[:, 1] - res.x_hat[:, 1]),
        ("Error in relative velocity vr (m/s)", -(res.x[:, 2] - res.x_hat[:, 2])),
        ("Normalized error in estimated theta", (res.theta - res.theta_hat) / res.theta),
    ]
    for ax, (label, y) in zip(axs.flat, panels):
        ax.plot(res.t, y)
        ax.set(title=label, xlabel="Time (seconds)")
        ax.grid(True)
    fig.suptitle("Figure 7: estimation errors")
    return _save(fig, out / "fig7_estimation_errors.png")


def output_error(res: LoopResult, out: Path) -> Path:
    return _time_plot(res.t, res.e_y, "Figure 8: observer switching function e_y (rad/s)", 3, out / "fig8_ey.png")
