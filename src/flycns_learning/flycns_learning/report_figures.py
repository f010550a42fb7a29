"""The report's figures (scripts/report), drawn from the rows and stored curves report.py reads."""
from __future__ import annotations

import pathlib

from flycns_bridge.bus_spec import FULL_BITS_PER_STEP

from .config import TrainConfig
from .report import MODES, PAPER_METHOD, REFERENCE, budget_display, seed_band, seed_groups

LIMBS = ("FR", "FL", "RR", "RL")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: the report runs headless
    import matplotlib.pyplot as plt

    return plt


def _color(method: str) -> str:
    return f"C{list(PAPER_METHOD).index(method)}"


def _budget_fraction(budget: str) -> float:
    return 1.0 if budget == REFERENCE else float(budget)


def _draw_mode(ax, rows: list[dict]) -> None:
    for b in sorted({_budget_fraction(r["budget"]) for r in rows}):
        ax.axvline(b * FULL_BITS_PER_STEP, color="0.85", lw=0.8, zorder=0)
    for r in rows:
        color = _color(r["method"])
        if r["S"] is not None and r["C"] is not None:
            ax.errorbar(r["C"], r["S"], yerr=r["S_sd"] or 0.0, fmt="^" if r["variant"] else "o", color=color,
                        capsize=3, zorder=3)
            ax.annotate(budget_display(r["budget"]), (r["C"], r["S"]),
                        textcoords="offset points", xytext=(5, 4), fontsize=7, color=color)
        elif r["S"] is not None:  # Central has no bus: its S is a level, not a point
            ax.axhline(r["S"], color=color, lw=1.0)
        if r["paper_S"] is not None and r["paper_C"] is not None:
            ax.scatter(r["paper_C"], r["paper_S"], marker="s", s=36, facecolors="none", edgecolors=color, zorder=2)
        elif r["paper_S"] is not None:
            ax.axhline(r["paper_S"], color=color, lw=1.0, ls=":")


def plot_s_vs_bits(rows: list[dict], path: pathlib.Path) -> pathlib.Path:
    """S against bits/step per mode: ours (held-out, error bar = the table's sd) and the paper's."""
    plt = _pyplot()
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    for ax, (mode, letter) in zip(axes, MODES.items()):
        _draw_mode(ax, [r for r in rows if r["mode"] == letter])
        ax.set_title(f"{mode} commands ({letter})", fontsize=10)
        ax.set_xlabel("logical bits per control step (grey: budget limits)")
        ax.set_xlim(-200, FULL_BITS_PER_STEP * 1.05)
    axes[0].set_ylabel("tracking score S")
    methods = [m for m in PAPER_METHOD if any(r["method"] == m for r in rows)]
    handles = [Line2D([], [], color=_color(m), marker="o", lw=0, label=PAPER_METHOD[m]) for m in methods]
    handles += [Line2D([], [], color="k", marker="o", lw=0, label="ours, held-out"),
                Line2D([], [], color="k", marker="^", lw=0, label="ours, a remedy (item 3)"),
                Line2D([], [], color="k", marker="s", markerfacecolor="none", lw=0, label="paper"),
                Line2D([], [], color="k", lw=1.0, label="Central, ours (no bus)"),
                Line2D([], [], color="k", lw=1.0, ls=":", label="Central, paper")]
    # two rows: one row of ten entries is wider than the figure and was clipped at both ends
    fig.legend(handles=handles, loc="lower center", ncol=-(-len(handles) // 2), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_learning_curves(curves: dict[str, list[tuple[int, float]]], paper: dict,
                         path: pathlib.Path) -> pathlib.Path:
    """The trainer's in-training eval_S at 25 % against PPO interactions, one line per recipe: a
    recipe trained on several seeds is their mean, with the band between their lowest and highest
    (report.seed_groups); the paper's final S as levels."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9.5, 4.6))
    seen: dict[str, int] = {}
    for name, runs in seed_groups(curves).items():
        method = name.split("_b", 1)[0]
        k = seen[method] = seen.get(method, -1) + 1
        steps, mean, low, high = seed_band(runs)
        x = [n / 1e6 for n in steps]
        several = len(runs) > 1
        label = f"{name}: mean of {len(runs)} seeds, band min-max" if several else name
        ax.plot(x, mean, color=_color(method), ls=("-", "--", "-.", ":")[k % 4], lw=2.0 if several else 1.0,
                label=label)
        if several:
            ax.fill_between(x, low, high, color=_color(method), alpha=0.15, lw=0)
    for method in seen:
        ref = paper.get((method, "0.25", "O"))
        if ref:
            ax.axhline(float(ref["S_mean"]), color=_color(method), lw=0.8, ls=":",
                       label=f"paper {PAPER_METHOD[method]} 25 %, after 206M")
    ax.set_ylim(top=max(ax.get_ylim()[1], 0.92))  # the paper's FlyCNS level (0.882) clear of the frame
    ax.set_xlabel("PPO interactions (millions; after the warm start)")
    # what runner.py scores eval_S on: the TrainConfig defaults, which scripts/train does not change
    ax.set_ylabel("eval_S (in training, official mode)")
    ax.set_title(f"learning curves at 25 % (sweep/curves)\ny: the trainer's eval_S, official commands, noise on, "
                 f"{TrainConfig.eval_resets} validation resets of seed {TrainConfig.eval_seed}", fontsize=9)
    # beside the axes: inside, a dozen entries hid the curves
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_send_rates(rates: dict[str, dict[str, tuple[list[float], list[float]]]], budgets: dict[str, str],
                    path: pathlib.Path) -> pathlib.Path:
    """Per-limb send rate up and down (both modes, scripted hatched), one panel per policy; line = budget."""
    plt = _pyplot()
    cols = min(3, len(rates))
    rows = -(-len(rates) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False, sharey=True)
    width = 0.2
    for ax, (name, modes) in zip(axes.flat, rates.items()):
        k = 0
        for d, direction in enumerate(("up", "down")):
            for mode, letter in MODES.items():
                if mode in modes:
                    ax.bar([i + (k - 1.5) * width for i in range(len(LIMBS))], modes[mode][d], width,
                           color=f"C{d}", hatch="//" if letter == "S" else None, edgecolor="w",
                           label=f"{direction}, {mode}")
                k += 1
        ax.axhline(_budget_fraction(budgets[name]), color="k", lw=0.8, ls="--")
        ax.set_xticks(range(len(LIMBS)), LIMBS)
        ax.set_ylim(0, 1.05)
        ax.set_title(name, fontsize=9)
    for ax in list(axes.flat)[len(rates):]:
        ax.axis("off")
    axes[0][0].set_ylabel("send rate (held-out; dashed: budget)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
