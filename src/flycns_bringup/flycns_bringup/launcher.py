"""Start, watch and stop a whole FlyCNS graph: sim, bus, four limbs and a coordinator (or central).

Every node is its own process, started from its package's installed executable (as `ros2 run`
would). The launcher waits for the bus to finish the run, then reads what the sim and the bus
wrote and prints one JSON summary: tracking score, bits per step, latency, rejections.
Options are checked before any process starts. Ctrl-C stops every process of the graph, and so
does a node dying, except one the graph can go on without once the run is under way (see
_goes_on_without); nothing is left running.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from flycns_bridge import auth
from flycns_bridge import qos as qos_names
from flycns_bridge.files import atomic_write
from flycns_bridge.link_faults import parse_link_faults
from flycns_bridge.bus_spec import NUM_LIMBS
from flycns_bridge.metering import mean_bits
from flycns_bridge.policy import load_policy
from flycns_bridge.schedule import parse_episodes, realtime_timing
from flycns_bridge.topics import COMMAND_SOURCES, TIMINGS

# package, executable: what `ros2 run` would start.
EXECUTABLES = {
    "sim": ("flycns_sim", "sim_node"),
    "bus": ("flycns_bridge", "bus_node"),
    "limb": ("flycns_limb", "limb_node"),
    "coordinator": ("flycns_coordinator", "coordinator_node"),
    "central": ("flycns_coordinator", "central_node"),
    "recorder": ("flycns_bridge", "recorder"),
}


def find_executable(package: str, name: str) -> str:
    """<prefix>/lib/<package>/<name> on AMENT_PREFIX_PATH, as `ros2 run` resolves it."""
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        path = pathlib.Path(prefix) / "lib" / package / name
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
    raise FileNotFoundError(f"executable {name} of package {package} not found on AMENT_PREFIX_PATH: "
                            "build the workspace (scripts/setup) and source .flycns_env")


@dataclass
class GraphConfig:
    policy: pathlib.Path
    out: pathlib.Path
    timing: str = "lockstep"
    commands: str = "official"
    episodes: str = "0"
    steps: int = 1000
    seed: int = 0
    noise: bool = True
    record: pathlib.Path | None = None
    record_all: bool = False
    qos: str = "reliable"
    qos_overrides: str = ""
    hard_cap_bits: float = 0.0
    timeout: float = 600.0
    rt_priority: int = 0  # > 0: every node runs SCHED_FIFO at this priority (Linux, needs the privilege)
    authenticate: bool = True  # packets carry a MAC under a per-run key (flycns_bridge.auth)
    link_faults: str = ""  # packet loss/delay in the senders' transport (flycns_bridge.link_faults; realtime)
    netns: str = ""  # each node runs in the network namespace NETNS_<node> (scripts/netns_graph makes them)
    extra_params: dict[str, dict[str, str]] = field(default_factory=dict)
    key: bytes | None = field(default=None, repr=False)  # drawn by start()


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: pathlib.Path
    cpu: list[tuple[float, float]] = field(default_factory=list)  # (monotonic s, CPU s) samples

    def sample_cpu(self) -> None:
        """Record this process's user+system CPU time (Linux /proc; nothing elsewhere)."""
        try:
            fields = pathlib.Path(f"/proc/{self.popen.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return
        self.cpu.append((time.monotonic(), (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS))


_CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


CPU_END_TOLERANCE_S = 0.25  # a node exits right after the last step: its last sample may precede it


def cpu_ms_per_step(procs: list[Proc], close_times: np.ndarray) -> dict:
    """CPU milliseconds each process spent per closed step, between the first and last step close.

    A node exits as soon as the run is over, so its last sample may come just before the last
    close; a sample within CPU_END_TOLERANCE_S of it stands in for it (the node had no steps left
    to work on). `total` is given only when every process was measured; otherwise `unmeasured`
    names the ones that were not (the launcher was starved of CPU, e.g. by SCHED_FIFO nodes).
    """
    if len(close_times) < 2:
        return {}
    t0, t1 = float(close_times[0]), float(close_times[-1])
    out: dict = {}
    missing = []
    for p in procs:
        if len(p.cpu) < 2 or p.cpu[0][0] > t0 or p.cpu[-1][0] < t1 - CPU_END_TOLERANCE_S:
            missing.append(p.name)
            continue
        t, c = np.array(p.cpu).T
        out[p.name] = round(float(np.interp(t1, t, c) - np.interp(t0, t, c)) * 1e3 / (len(close_times) - 1), 3)
    if missing:
        out["unmeasured"] = missing
    elif out:
        out["total"] = round(sum(out.values()), 3)
    return out


def check_config(cfg: GraphConfig) -> None:
    """Raise ValueError naming the option, before anything starts: a value the nodes would only
    refuse once seven processes are up (or that would stall the run until --timeout)."""
    if cfg.timing not in TIMINGS:
        raise ValueError(f"--timing {cfg.timing!r} is not one of {TIMINGS}")
    if cfg.commands not in COMMAND_SOURCES:
        raise ValueError(f"--commands {cfg.commands!r} is not one of {COMMAND_SOURCES}")
    try:
        parse_episodes(cfg.episodes)
    except ValueError as exc:
        raise ValueError(f"--episodes: {exc} (ids like 0-7, 3 or 0,2,5)") from None
    for option, value, ok, need in (("--steps", cfg.steps, cfg.steps >= 1, "at least 1"),
                                    ("--timeout", cfg.timeout, cfg.timeout > 0, "positive"),
                                    ("--hard-cap-bits", cfg.hard_cap_bits, cfg.hard_cap_bits >= 0, "0 (off) or more")):
        if not ok:
            raise ValueError(f"{option} {value}: must be {need}")
    qos_names.parse_profile(cfg.qos)
    qos_names.parse_overrides(cfg.qos_overrides)
    _check_bus_params(cfg.extra_params.get("bus", {}))
    if cfg.record is not None:
        check_bag_folder(cfg.record, cfg.out)


def _check_bus_params(params: dict[str, str]) -> None:
    """The bus's realtime parameters, if given, as the bus checks them when it starts."""
    realtime_timing(**{name: params[name] for name in ("rate_hz", "descend_offset", "act_offset")
                       if name in params})


def check_bag_folder(record: pathlib.Path, out: pathlib.Path) -> None:
    """Refuse a bag folder the recorder would refuse (it writes only a new or empty folder), or
    one the launcher itself fills before the recorder starts (the run folder or one above it)."""
    if record.exists() and not record.is_dir():
        raise ValueError(f"--record {record}: exists and is not a folder")
    if record.is_dir() and any(record.iterdir()):
        raise ValueError(f"--record {record}: exists and is not empty; the recorder never overwrites a bag "
                         "(give a new folder, or remove this one)")
    if out.resolve().is_relative_to(record.resolve()):
        raise ValueError(f"--record {record}: the run folder {out} would be inside the bag; give another folder")


def _ros_args(node_name: str, params: dict[str, object]) -> list[str]:
    args = ["--ros-args", "-r", f"__node:={node_name}"]
    for key, value in params.items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        elif isinstance(value, (str, pathlib.Path)):
            # rcl reads the value as YAML: quoted, "*=loss:0.1" is a string, not an alias, and ""
            # is the empty string (rcl cannot parse "name:=").
            value = "'" + str(value).replace("'", "''") + "'"
        args += ["-p", f"{key}:={value}"]
    return args


def node_specs(cfg: GraphConfig) -> list[tuple[str, str, dict[str, object]]]:
    """(process name, role, parameters) of every node the graph needs."""
    parse_link_faults(cfg.link_faults)
    if cfg.link_faults and cfg.timing != "realtime":
        raise ValueError("link faults need --timing realtime: lockstep waits for every packet, so a lost one stalls it")
    policy = load_policy(cfg.policy)
    common = {"qos": cfg.qos, "qos_overrides": cfg.qos_overrides}
    # Every node counts a recorder among the readers it must reach before it reports ready.
    recorder = {"recorder": "none" if cfg.record is None else "all" if cfg.record_all else "bus"}
    budget = float(policy.manifest.get("budget") or 0.0)
    architecture = "modular" if policy.modular else "central"
    specs = [
        ("bus", "bus", {**common, "timing": cfg.timing, "architecture": architecture,
                        "episodes": cfg.episodes, "steps": cfg.steps, "budget_fraction": budget,
                        "stats_path": str(cfg.out / "bus_stats.npz"), **recorder}),
        ("sim", "sim", {**common, **recorder, "architecture": architecture, "timing": cfg.timing,
                        "command_source": cfg.commands, "steps": cfg.steps,
                        "seed": cfg.seed, "noise": cfg.noise, "result_path": str(cfg.out / "sim_result.json"),
                        "trace_path": str(cfg.out / "sim_trace.npz")}),
    ]
    if policy.modular:
        cap = {"hard_cap_bits_per_step": cfg.hard_cap_bits, "timing": cfg.timing, "link_faults": cfg.link_faults,
               "link_fault_seed": cfg.seed}
        specs += [(f"limb_{i}", "limb", {**common, **cap, **recorder, "limb": i, "policy_dir": str(policy.folder)})
                  for i in range(NUM_LIMBS)]
        specs.append(("coordinator", "coordinator", {**common, **cap, **recorder, "policy_dir": str(policy.folder)}))
    else:
        specs.append(("central", "central", {**common, **recorder, "policy_dir": str(policy.folder)}))
    if cfg.record is not None:
        specs.append(("recorder", "recorder", {**common, "bag": str(cfg.record), "all": cfg.record_all,
                                                "architecture": architecture}))
    for name, _, params in specs:
        params.update(cfg.extra_params.get(name, {}))
    return specs


def _process_env(cfg: GraphConfig, name: str, params: dict[str, object]) -> dict[str, str]:
    """The environment of one node: the run's key, and a node writing throttled topics gets its
    Fast DDS profile file (`qos` throttles the packet topics; `qos_overrides` any packet or data
    topic)."""
    env = {k: v for k, v in os.environ.items() if k not in (auth.KEY_ENV, auth.KEY_FILE_ENV)}
    if cfg.key is not None:
        env[auth.KEY_ENV] = cfg.key.hex()  # the environment, never a parameter or a topic
    env.update(throttle_env(cfg, name, params))
    return env


def throttle_env(cfg: GraphConfig, name: str, params: dict[str, object]) -> dict[str, str]:
    """What node `name` needs in its environment for the topics it writes throttled: its Fast DDS
    profile file, written into OUT (slots, acks and statistics are never throttled)."""
    profiles = qos_names.written_profiles(name, str(params.get("qos", cfg.qos)),
                                          qos_names.parse_overrides(str(params.get("qos_overrides", ""))))
    return qos_names.throttle_env(profiles, cfg.out / f"fastdds_{name}.xml")


def start(cfg: GraphConfig) -> list[Proc]:
    """Start every node of the graph; a bad configuration raises before any process starts."""
    check_config(cfg)
    # Every executable is found first: a missing one must not leave the others running.
    plan = [(name, find_executable(*EXECUTABLES[role]), params) for name, role, params in node_specs(cfg)]
    cfg.out.mkdir(parents=True, exist_ok=True)
    (cfg.out / "logs").mkdir(exist_ok=True)
    for stale in ("sim_result.json", "sim_trace.npz", "bus_stats.npz", auth.RUN_KEY_FILE):
        (cfg.out / stale).unlink(missing_ok=True)
    # A key given to this process (a graph spanning hosts) is the run's; else a fresh one.
    cfg.key = (auth.key_from_env() or auth.new_key()) if cfg.authenticate else None
    procs = []
    for name, exe, params in plan:
        log = cfg.out / "logs" / f"{name}.log"
        with open(log, "wb") as f:
            # `ip netns exec` execs the node in place, so the pid is still the node's.
            wrap = ["ip", "netns", "exec", f"{cfg.netns}_{name}"] if cfg.netns else []
            popen = subprocess.Popen([*wrap, exe, *_ros_args(name, params)], stdout=f, stderr=subprocess.STDOUT,
                                     env=_process_env(cfg, name, params), start_new_session=True,
                                     preexec_fn=_realtime_scheduling(cfg.rt_priority))
        procs.append(Proc(name, popen, log))
    (cfg.out / "pids.json").write_text(json.dumps({p.name: p.popen.pid for p in procs}, indent=1))
    return procs


def check_rt_priority(priority: int) -> None:
    """Raise ValueError, before anything starts, if this process may not use SCHED_FIFO `priority`."""
    if priority <= 0:
        return
    if not hasattr(os, "SCHED_FIFO"):
        raise ValueError("--rt-priority needs Linux real-time scheduling (os.SCHED_FIFO)")
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        raise ValueError(f"--rt-priority {priority} outside SCHED_FIFO's {low}..{high}")
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise ValueError("--rt-priority: no permission for SCHED_FIFO (root or CAP_SYS_NICE, or an rtprio limit)") from None
    os.sched_setscheduler(0, before[0], before[1])


def _realtime_scheduling(priority: int) -> Callable[[], None] | None:
    """A preexec hook that puts the child (and so every thread it starts) under SCHED_FIFO.

    A woken FIFO node runs at once and until it blocks, instead of waiting out the time-sharing
    scheduler's wake-up granularity behind other processes; nodes block within a message or two,
    and Linux keeps 5 % of each second for everything else (sched_rt_runtime_us)."""
    if priority <= 0:
        return None
    return lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


def stop(procs: list[Proc], grace: float = 5.0) -> None:
    """SIGINT every live process, then SIGKILL whatever has not exited after `grace` seconds."""
    for p in procs:
        if p.popen.poll() is None:
            p.popen.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.popen.wait(timeout=max(deadline - time.monotonic(), 0.1))
        except subprocess.TimeoutExpired:
            p.popen.kill()
            p.popen.wait()


def _echo_progress(log: pathlib.Path, offset: int) -> int:
    """Print the sim's new "episode ... done" lines; return the new read offset."""
    try:
        with open(log, "rb") as f:
            f.seek(offset)
            text = f.read()
    except OSError:
        return offset
    done = text.rfind(b"\n") + 1  # only whole lines
    for line in text[:done].decode(errors="replace").splitlines():
        if "]: episode " in line:
            print(f"[start_graph] {line.split(']: ', 1)[-1]}", file=sys.stderr)
    return offset + done


def _tail(path: pathlib.Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


PASSIVE_NODES = ("recorder",)  # observers: their death never stops control
# Realtime: a silent limb or coordinator leaves the others acting on their caches and the sim
# holding that leg's last command, as on a real bus. Lockstep waits for every report by design.
DEGRADABLE_NODES = (*(f"limb_{i}" for i in range(NUM_LIMBS)), "coordinator")


class RunFailed(RuntimeError):
    """The run ended early; `summary` holds what it completed and why it ended."""

    def __init__(self, message: str, summary: dict) -> None:
        super().__init__(message)
        self.summary = summary


def _goes_on_without(cfg: GraphConfig, name: str, bus_log: pathlib.Path) -> bool:
    """Whether the graph goes on without node `name` once the run is under way: an observer
    always; in realtime, a limb or the coordinator. A node that dies before the first step is a
    broken graph (the first episode waits for every node of the table, so it would never begin)."""
    if name not in PASSIVE_NODES and not (cfg.timing == "realtime" and name in DEGRADABLE_NODES):
        return False
    return "step 0 begins" in _tail(bus_log, 10_000)


def run(cfg: GraphConfig, on_start: Callable[[list[Proc]], None] | None = None) -> dict:
    """Run the graph to completion and return its summary (also in OUT/summary.json).

    Once the first step has begun, a passive node's death (the recorder) and, in realtime, a
    limb's or the coordinator's are logged in `degraded` and the run goes on. Anything else that ends it early raises RunFailed
    naming the node, after writing the summary of the steps it completed with `ended` saying why.
    `on_start` sees the started processes (tests use it to inject faults).
    """
    procs = start(cfg)
    if on_start is not None:
        on_start(procs)
    bus = next(p for p in procs if p.name == "bus")
    sim = next(p for p in procs if p.name == "sim")
    t0 = time.monotonic()
    seen, degraded, ended = 0, [], "completed"
    try:
        while bus.popen.poll() is None:
            seen = _echo_progress(sim.log, seen)
            for p in procs:
                if p is bus or p.popen.poll() is None or p.popen.returncode == 0 or p.name in {d["node"] for d in degraded}:
                    continue
                why = f"node {p.name} died (exit {p.popen.returncode})"
                if not _goes_on_without(cfg, p.name, bus.log):
                    raise RuntimeError(f"{why}; its log ends:\n{_tail(p.log)}")
                degraded.append({"node": p.name, "exit": p.popen.returncode, "at_s": round(time.monotonic() - t0, 2)})
                print(f"[start_graph] {why}: the graph goes on without it", file=sys.stderr)
            if time.monotonic() - t0 > cfg.timeout:
                raise RuntimeError(f"the run did not finish within {cfg.timeout:.0f} s")
            for p in procs:
                p.sample_cpu()
            time.sleep(0.02)
        if bus.popen.returncode != 0:
            raise RuntimeError(f"the bus stopped the run (exit {bus.popen.returncode}):\n{_tail(bus.log)}")
        # Let the other nodes see STOP and flush their files.
        deadline = time.monotonic() + 10.0
        while any(p.popen.poll() is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.05)
        _echo_progress(sim.log, seen)
    except RuntimeError as exc:
        ended = str(exc)
    except KeyboardInterrupt:
        ended = "interrupted"
    finally:
        stop(procs)  # SIGINT: the bus and the sim write what they have before they exit
        _leave_run_key(cfg)
    summary = summarize(cfg.out)
    summary.update(ended=ended.splitlines()[0], degraded=degraded, wall_s=round(time.monotonic() - t0, 2))
    if BUS_STATS not in summary["missing"]:  # read once already: a torn file is "missing", not a crash here
        cpu = cpu_ms_per_step(procs, np.load(cfg.out / BUS_STATS)["close_time"])
        if cpu:
            summary["cpu_ms_per_step"] = cpu
    atomic_write(cfg.out / "summary.json", lambda f: f.write(json.dumps(summary, indent=1, allow_nan=False).encode()))
    if ended == "interrupted":
        raise KeyboardInterrupt
    if ended != "completed":
        raise RunFailed(ended, summary)
    return summary


def _leave_run_key(cfg: GraphConfig) -> None:
    """Once every node is gone the key guards nothing; the audit of the run's bag needs it."""
    if cfg.key is not None:
        leave_run_key(cfg.key, [f for f in (cfg.out, cfg.record) if f is not None and f.is_dir()])


def leave_run_key(key: bytes, folders: list[pathlib.Path]) -> None:
    """Write the run's key as auth.RUN_KEY_FILE into each folder, readable by its owner only."""
    for folder in folders:
        path = folder / auth.RUN_KEY_FILE
        atomic_write(path, lambda f: f.write(key.hex().encode()), mode=0o600)


SIM_RESULT, BUS_STATS = "sim_result.json", "bus_stats.npz"
SIM_KEYS = ("episodes", "partial_episodes", "S", "S_per_episode", "falls", "R_v", "NS_pct")
BUS_KEYS = ("bits_per_step", "bits_up_per_step", "bits_down_per_step", "bits_fraction_of_full", "wire_bytes_per_step",
            "steps", "rejected", "refused_over_budget", "missed_deadline", "reject_reasons", "bus_events")


def summarize(out: pathlib.Path) -> dict:
    """One summary of a run from the files the sim and the bus wrote; a run that ended early
    summarizes what it completed (an episode cut short counts with the steps it ran, `partial`).

    A file that is missing or unreadable (its node died before writing it) gives null values
    and is named in `missing`: never zeros that read as "nothing was sent", nor NaN, which is
    not JSON. A mean over no finished episode is null too."""
    summary: dict = {"missing": []}
    try:
        results = json.loads((out / SIM_RESULT).read_text())
    except (OSError, ValueError):
        results = None
        summary["missing"].append(SIM_RESULT)
    try:
        stats = dict(np.load(out / BUS_STATS))
    except (OSError, ValueError):
        stats = None
        summary["missing"].append(BUS_STATS)
    summary.update(_sim_summary(results) if results is not None else dict.fromkeys(SIM_KEYS))
    summary.update(_bus_summary(stats) if stats is not None else dict.fromkeys(BUS_KEYS))
    for key in ("latency_ms_p50", "latency_ms_p99", "latency_ms_max", "missed_commands"):
        values = [r[key] for r in results or () if key in r]
        if values:
            summary[key] = float(np.max(values) if key.endswith(("max", "p99")) or key == "missed_commands"
                                 else np.median(values))
    return summary


def _mean_or_none(values: list[float], skip_nan: bool = False) -> float | None:
    """The mean of `values` (of those that are not NaN if `skip_nan`); None where it is not a number."""
    if skip_nan:
        values = [v for v in values if np.isfinite(v)]
    mean = float(np.mean(values)) if values else float("nan")
    return mean if np.isfinite(mean) else None


def _sim_summary(results: list[dict]) -> dict:
    return {
        "episodes": [r["episode"] for r in results],
        "partial_episodes": [r["episode"] for r in results if r.get("partial")],
        "S": _mean_or_none([r["S"] for r in results]),
        "S_per_episode": [round(r["S"], 4) for r in results],
        "falls": int(sum(1 for r in results if not r["completed"])),
        "R_v": _mean_or_none([r["R_v"] for r in results], skip_nan=True),
        "NS_pct": _mean_or_none([r["NS_pct"] for r in results], skip_nan=True),
    }


def _bus_summary(stats: dict) -> dict:
    steps = len(stats["step"])
    bits = mean_bits(stats["bits"])
    summary = {
        "bits_per_step": bits.total,
        "bits_up_per_step": bits.up,
        "bits_down_per_step": bits.down,
        "bits_fraction_of_full": bits.fraction_of_full,
        "wire_bytes_per_step": float(stats["wire_bytes"].sum() / max(steps, 1)),
        "steps": steps,
        "rejected": int(stats["rejected"].sum()),
        "refused_over_budget": int(stats["refused_over_budget"].sum()),
        "missed_deadline": int(stats["missed_deadline"].sum()),
        "reject_reasons": [str(r) for r in stats["reasons"]],
        "bus_events": [str(e) for e in stats.get("events", ())],
    }
    closes = stats["close_time"]
    if len(closes) > 1 and closes[-1] > closes[0]:  # a run stopped at once closes its steps together
        summary["steps_per_s"] = float((len(closes) - 1) / (closes[-1] - closes[0]))
    return summary


def default_policy(root: pathlib.Path) -> pathlib.Path:
    """The shipped default policy: the folder named in policies/DEFAULT."""
    marker = root / "policies" / "DEFAULT"
    try:
        folder = root / "policies" / marker.read_text().strip()
    except OSError:
        raise FileNotFoundError(f"{marker} is missing: pass --policy") from None
    if not (folder / "manifest.json").is_file():
        raise FileNotFoundError(f"{marker} names {folder}, which is not a policy folder")
    return folder


def _interrupt_on(signum: int, _frame) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def stop_on_signals() -> None:
    """Make SIGTERM (timeout, kill, CI) and SIGHUP (a closed terminal) stop a graph as Ctrl-C does.

    The nodes run in their own sessions, so nothing else would stop them if this process died.
    SIGINT is set too: a shell starts background jobs with it ignored, and Python keeps it so.
    Every program that calls `run` calls this first."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, _interrupt_on)


def main(argv: list[str] | None = None) -> int:
    stop_on_signals()
    root = pathlib.Path(os.environ.get("FLYCNS_ROOT", pathlib.Path.cwd()))
    ap = argparse.ArgumentParser(prog="start_graph", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", type=pathlib.Path, help="policy folder (default: the shipped default)")
    ap.add_argument("--timing", choices=TIMINGS, default="lockstep")
    ap.add_argument("--commands", choices=COMMAND_SOURCES, default="official")
    ap.add_argument("--episodes", default="0-7", help="episode (reset) ids: 0-7 is the paper's 8 resets")
    ap.add_argument("--steps", type=int, default=1000, help="control steps per episode")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-noise", action="store_true", help="observation noise off")
    ap.add_argument("--record", type=pathlib.Path, help="record a bag into this new folder")
    ap.add_argument("--record-all", action="store_true", help="record every topic, not only the bus")
    ap.add_argument("--qos", default="reliable", help="reliable | best_effort | throttled_<bytes/s>")
    ap.add_argument("--qos-overrides", default="", help="/topic=profile,... per-topic profiles")
    ap.add_argument("--hard-cap-bits", type=float, default=0.0, help="hard budget cap, bits/step (0 = off)")
    ap.add_argument("--out", type=pathlib.Path, default=root / "runs" / "graph", help="run folder")
    ap.add_argument("--timeout", type=float, default=900.0, help="give up after this many seconds")
    ap.add_argument("--rt-priority", type=int, default=0,
                    help="run every node SCHED_FIFO at this priority (1-99; Linux, root or CAP_SYS_NICE)")
    ap.add_argument("--link-faults", default="",
                    help="realtime: loss/delay per packet topic, e.g. '*=loss:0.1;delay_ms:5;jitter_ms:2'")
    ap.add_argument("--netns", default="", help="run node N in network namespace NETNS_N (see scripts/netns_graph)")
    ap.add_argument("--no-auth", action="store_true",
                    help="packets without a MAC: any process on the domain can forge them (for comparison)")
    ap.add_argument("--plot", action="store_true", help="also draw the paths into OUT/trajectory.png")
    a = ap.parse_args(argv)
    try:
        cfg = GraphConfig(policy=a.policy or default_policy(root), out=a.out, timing=a.timing, commands=a.commands,
                          episodes=a.episodes, steps=a.steps, seed=a.seed, noise=not a.no_noise, record=a.record,
                          record_all=a.record_all, qos=a.qos, qos_overrides=a.qos_overrides,
                          hard_cap_bits=a.hard_cap_bits, timeout=a.timeout, rt_priority=a.rt_priority,
                          authenticate=not a.no_auth, link_faults=a.link_faults, netns=a.netns)
        check_config(cfg)
        check_rt_priority(cfg.rt_priority)
        print(f"[start_graph] {cfg.policy.name}: {cfg.timing}, {cfg.commands} commands, episodes {cfg.episodes}, "
              f"{cfg.steps} steps; logs in {cfg.out / 'logs'}", file=sys.stderr)
        summary = run(cfg)
    except KeyboardInterrupt:
        print("[start_graph] interrupted: every node was stopped", file=sys.stderr)
        return 130
    except (RuntimeError, FileNotFoundError, ValueError) as exc:
        print(f"[start_graph] failed: {exc}", file=sys.stderr)
        if isinstance(exc, RunFailed):
            print(f"[start_graph] what it completed: {cfg.out / 'summary.json'}", file=sys.stderr)
        return 1
    summary["policy"] = str(cfg.policy)
    if a.plot:
        from .plot_run import plot_run

        summary["plot"] = str(plot_run(cfg.out))
    print(json.dumps(summary, indent=1, allow_nan=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
