"""The launcher's checks before anything starts and its summary of a run's files, without ROS."""
import json
import pathlib
import signal
from collections import Counter

import pytest

from flycns_bridge.metering import StepStats, write_history
from flycns_bringup import launcher
from flycns_bringup.launcher import GraphConfig, check_config, start, summarize

POLICY = pathlib.Path(__file__).resolve().parents[2] / "policies" / "full"


def _sim_result(out: pathlib.Path, results: list[dict]) -> None:
    (out / "sim_result.json").write_text(json.dumps(results))


def _bus_stats(out: pathlib.Path, steps: int, bits: tuple[int, int] = (100, 300)) -> None:
    history = [StepStats(0, s, bits=list(bits)) for s in range(steps)]
    write_history(str(out / "bus_stats.npz"), history, Counter(), [0.02 * s for s in range(steps)])


EPISODE = {"episode": 0, "S": 0.9, "completed": True, "R_v": 0.8, "NS_pct": 0.5}


def _valid_json(summary: dict) -> dict:
    return json.loads(json.dumps(summary, allow_nan=False))  # raises on NaN


def test_a_complete_run_summarizes_both_files_and_misses_nothing(tmp_path):
    _sim_result(tmp_path, [EPISODE])
    _bus_stats(tmp_path, 10)
    s = _valid_json(summarize(tmp_path))
    assert s["missing"] == []
    assert s["steps"] == 10 and s["bits_per_step"] == 400.0 and s["S"] == pytest.approx(0.9)


def test_a_missing_bus_statistics_file_gives_nulls_not_zeros(tmp_path):
    _sim_result(tmp_path, [EPISODE])
    s = _valid_json(summarize(tmp_path))
    assert s["missing"] == ["bus_stats.npz"]
    assert s["steps"] is None and s["bits_per_step"] is None and s["rejected"] is None
    assert s["S"] == pytest.approx(0.9) and s["episodes"] == [0]


def test_a_missing_sim_result_gives_nulls_and_valid_json(tmp_path):
    _bus_stats(tmp_path, 5)
    s = _valid_json(summarize(tmp_path))
    assert s["missing"] == ["sim_result.json"]
    assert s["S"] is None and s["R_v"] is None and s["NS_pct"] is None and s["episodes"] is None
    assert s["steps"] == 5


def test_an_unreadable_file_counts_as_missing(tmp_path):
    (tmp_path / "sim_result.json").write_text("{cut")
    (tmp_path / "bus_stats.npz").write_bytes(b"not an npz")
    s = _valid_json(summarize(tmp_path))
    assert s["missing"] == ["sim_result.json", "bus_stats.npz"]


def test_no_finished_episode_gives_null_means_not_nan(tmp_path):
    _sim_result(tmp_path, [])
    _bus_stats(tmp_path, 0)
    s = _valid_json(summarize(tmp_path))
    assert s["missing"] == [] and s["episodes"] == [] and s["S"] is None and s["R_v"] is None
    assert s["steps"] == 0 and s["bits_per_step"] == 0.0  # the bus wrote its file: it closed no step


def test_episodes_without_a_moving_command_leave_r_v_null(tmp_path):
    _sim_result(tmp_path, [{**EPISODE, "R_v": float("nan"), "NS_pct": float("nan")}])
    s = _valid_json(summarize(tmp_path))
    assert s["R_v"] is None and s["NS_pct"] is None and s["S"] == pytest.approx(0.9)


def _cfg(tmp_path, **kw) -> GraphConfig:
    return GraphConfig(policy=POLICY, out=tmp_path / "run", **kw)


@pytest.mark.parametrize("kw, match", [
    ({"steps": 0}, "--steps 0: must be at least 1"),
    ({"steps": -5}, "--steps -5"),
    ({"episodes": "abc"}, "--episodes: 'abc'"),
    ({"episodes": "7-0"}, "runs backwards"),
    ({"episodes": "0,0"}, "repeat"),
    ({"episodes": ""}, "no episodes"),
    ({"timeout": 0.0}, "--timeout 0.0: must be positive"),
    ({"hard_cap_bits": -1.0}, "--hard-cap-bits"),
    ({"timing": "fast"}, "--timing 'fast'"),
    ({"commands": "joystick"}, "--commands 'joystick'"),
    ({"qos": "fastest"}, "fastest"),
    ({"extra_params": {"bus": {"rate_hz": "0"}}}, "rate_hz 0.0: must be positive"),
    ({"extra_params": {"bus": {"descend_offset": "0.7"}}}, "descend_offset 0.7"),
])
def test_a_bad_option_is_refused_with_its_name(tmp_path, kw, match):
    with pytest.raises(ValueError, match=match):
        check_config(_cfg(tmp_path, **kw))


def test_good_options_pass(tmp_path):
    check_config(_cfg(tmp_path, episodes="0-2,5", steps=1, record=tmp_path / "bag"))
    (tmp_path / "empty").mkdir()
    check_config(_cfg(tmp_path, record=tmp_path / "empty"))  # the recorder takes an empty folder


def test_a_bag_folder_the_recorder_would_refuse_is_refused(tmp_path):
    bag = tmp_path / "bag1"
    bag.mkdir()
    (bag / "bag1_0.mcap").write_bytes(b"an earlier run")
    with pytest.raises(ValueError, match="exists and is not empty"):
        check_config(_cfg(tmp_path, record=bag))
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        check_config(_cfg(tmp_path, record=tmp_path / "file"))
    with pytest.raises(ValueError, match="inside the bag"):  # the launcher fills the run folder first
        check_config(GraphConfig(policy=POLICY, out=tmp_path / "b" / "run", record=tmp_path / "b"))


def test_start_refuses_a_bad_config_before_it_creates_anything(tmp_path):
    with pytest.raises(ValueError, match="--steps"):
        start(_cfg(tmp_path, steps=0))
    assert not (tmp_path / "run").exists()  # no run folder, no log, no process


@pytest.fixture
def keep_signal_handlers():
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


def test_start_graph_exits_non_zero_on_a_used_bag_folder_and_starts_nothing(tmp_path, capsys, keep_signal_handlers):
    bag = tmp_path / "bag1"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    code = launcher.main(["--policy", str(POLICY), "--out", str(tmp_path / "run"), "--record", str(bag)])
    assert code == 1
    assert f"--record {bag}: exists and is not empty" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def _bus_log(tmp_path, text: str) -> pathlib.Path:
    log = tmp_path / "bus.log"
    log.write_text(text)
    return log


def test_a_recorder_that_dies_before_the_first_step_ends_the_run(tmp_path):
    waiting = _bus_log(tmp_path, "[INFO] [bus]: bus: lockstep, modular, episodes [0], waiting for [...]\n")
    assert not launcher._goes_on_without(_cfg(tmp_path), "recorder", waiting)
    under_way = _bus_log(tmp_path, "[INFO] [bus]: episode 0: step 0 begins\n")
    assert launcher._goes_on_without(_cfg(tmp_path), "recorder", under_way)


def test_only_realtime_goes_on_without_a_limb_and_only_once_under_way(tmp_path):
    under_way = _bus_log(tmp_path, "[INFO] [bus]: episode 0: step 0 begins\n")
    assert launcher._goes_on_without(_cfg(tmp_path, timing="realtime"), "limb_2", under_way)
    assert not launcher._goes_on_without(_cfg(tmp_path), "limb_2", under_way)
    assert not launcher._goes_on_without(_cfg(tmp_path, timing="realtime"), "sim", under_way)
    waiting = _bus_log(tmp_path, "")
    assert not launcher._goes_on_without(_cfg(tmp_path, timing="realtime"), "limb_2", waiting)
