"""Figures of an evaluation: top-down paths against the command-integrated reference, and an MP4."""
from __future__ import annotations

import os
import pathlib

import numpy as np

from flycns_sim.evaluation import EvalResult


def reference_path(initial_xy: np.ndarray, initial_yaw: float, command: np.ndarray, ctrl_dt: float) -> np.ndarray:
    """Integrate body-frame commands (T, 3) from a start pose: the path a perfect tracker would take (T + 1, 2)."""
    yaw = initial_yaw + np.concatenate([[0.0], np.cumsum(command[:, 2] * ctrl_dt)])[:-1]
    vx, vy = command[:, 0], command[:, 1]
    world = np.stack([np.cos(yaw) * vx - np.sin(yaw) * vy, np.sin(yaw) * vx + np.cos(yaw) * vy], axis=-1)
    return initial_xy + np.concatenate([np.zeros((1, 2)), np.cumsum(world * ctrl_dt, axis=0)])


def plot_xy(result: EvalResult, path: str | pathlib.Path, resets: list[int] | None = None) -> pathlib.Path:
    """One panel per reset: actual base path (solid) and reference (dashed), start marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traj = result.trajectory
    resets = list(range(len(traj["base_xy"]))) if resets is None else resets
    cols = min(4, len(resets))
    rows = -(-len(resets) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    for ax, k in zip(axes.flat, resets):
        ref = reference_path(traj["initial_xy"][k], traj["initial_yaw"][k], traj["command"][k], result.ctrl_dt)
        actual = np.concatenate([traj["initial_xy"][k][None], traj["base_xy"][k]])
        ax.plot(ref[:, 0], ref[:, 1], "--", color="0.5", label="command")
        ax.plot(actual[:, 0], actual[:, 1], color="C0", label="robot")
        ax.plot(*actual[0], "ko", ms=4)
        failed = np.flatnonzero(traj["failed"][k])
        if failed.size:
            ax.plot(*traj["base_xy"][k][failed[0]], "rx", ms=8, label="fall")
        ax.set_title(f"reset {k}: S={result.per_reset['S'][k]:.3f}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(resets):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"{result.mode} commands,\ntop-down path (m)" if cols == 1 else f"{result.mode} commands, top-down path (m)")
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def render_mp4(
    model, qpos: np.ndarray, path: str | pathlib.Path, ctrl_dt: float, width: int = 320, height: int = 240
) -> pathlib.Path:
    """Render a qpos trajectory (T, nq) headlessly (MUJOCO_GL=egl) to MP4 with the tracking camera.

    The visual meshes are not shipped, so the collision geoms (group 3) stand in for the body.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")  # only effective if mujoco is not imported yet
    import mujoco

    try:
        import imageio.v2 as imageio

        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as exc:  # EGL missing or broken, or imageio absent
        raise RuntimeError(
            f"Headless rendering is unavailable ({exc}). It needs MUJOCO_GL=egl set before "
            "Python first imports mujoco, Debian's libegl1 libegl-mesa0 libgl1-mesa-dri, "
            "and imageio + imageio-ffmpeg."
        ) from exc
    option = mujoco.MjvOption()
    option.geomgroup[3] = 1
    data = mujoco.MjData(model)
    path = pathlib.Path(path)
    try:
        with imageio.get_writer(path, fps=int(round(1 / ctrl_dt)), codec="libx264") as writer:
            for q in qpos:
                data.qpos[:] = q
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera="track", scene_option=option)
                writer.append_data(renderer.render())
    except (OSError, RuntimeError) as exc:
        raise RuntimeError(f"Writing {path} failed ({exc}); is imageio-ffmpeg installed?") from exc
    finally:
        renderer.close()
    return path
