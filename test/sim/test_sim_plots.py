import numpy as np

from flycns_sim.evaluation import evaluate
from flycns_sim.plots import plot_xy, reference_path


def test_reference_path_integrates_body_frame_commands():
    straight = reference_path(np.zeros(2), np.pi / 2, np.tile([1.0, 0.0, 0.0], (50, 1)), 0.02)
    np.testing.assert_allclose(straight[-1], [0.0, 1.0], atol=1e-12)
    circle = reference_path(np.zeros(2), 0.0, np.tile([1.0, 0.0, 1.0], (int(round(2 * np.pi / 0.002)), 1)), 0.002)
    np.testing.assert_allclose(circle[-1], [0.0, 0.0], atol=5e-3)  # one full turn of radius 1


class _StandStill:
    def __call__(self, obs, step):
        n = len(obs["state"])
        return np.zeros((n, 12)), {"bits_up": np.full(n, 10.0)}


def test_evaluation_reports_controller_info_and_plots_paths(tmp_path):
    result = evaluate(_StandStill(), "scripted", num_resets=2, steps=20, noise=False)
    assert result.trajectory["base_xy"].shape == (2, 20, 2)
    np.testing.assert_allclose(result.per_reset["bits_up"], 10.0)
    assert result.summary()["bits_up"] == 10.0
    out = plot_xy(result, tmp_path / "xy.png")
    assert out.stat().st_size > 1000
