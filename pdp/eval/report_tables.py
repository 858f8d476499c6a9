"""The report's markdown tables, from result dicts to rows: sampling strategies, baselines
and ablations on pushes, tracking, network size, text to motion with its confusion matrix,
and the datasets. Pure functions of their arguments (an evaluation's results as
``pdp eval --json`` writes them); nothing here runs, trains or reads a file."""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping


def fmt(v, digits: int = 1, pct: bool = False) -> str:
    """A number for a table cell: ``pct`` as a percentage of a fraction; none (or not finite) as –."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{100 * v:.{digits}f}" if pct else f"{v:.{digits}f}"


def _table(header: Iterable[str], rows: Iterable[str]) -> str:
    header = list(header)
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *rows])


def _tracking_cells(r: Mapping) -> list[str]:
    """Success and the tracking errors: E_g-mpjpe, E_mpjpe, E_vel, E_acc."""
    return [fmt(r.get("success_rate"), pct=True), fmt(r.get("g_mpjpe_mm")), fmt(r.get("mpjpe_mm")),
            fmt(r.get("vel_mm"), 2), fmt(r.get("acc_mm"), 2)]


TRACKING_COLUMNS = ("Success (%) ↑", "E_g-mpjpe ↓", "E_mpjpe ↓", "E_vel ↓", "E_acc ↓")


def strategy_row(strategy: str, track: Mapping, push: Mapping) -> str:
    """One sampling strategy ("noisy-clean": noisy state, clean action): its tracking results
    and its in-distribution push results (either empty where the task has no experts)."""
    state, action = strategy.split("-")
    cells = [state, action, *_tracking_cells(track), fmt(push.get("survival_rate"), pct=True), fmt(push.get("fpc_mm"))]
    return "| " + " | ".join(cells) + " |"


def strategies_table(rows: Iterable[tuple[str, Mapping, Mapping]]) -> str:
    """(strategy, tracking results, id push results) per row."""
    return _table(("State", "Action", *TRACKING_COLUMNS, "Success ID (%) ↑", "FPC (mm) ↓"),
                  (strategy_row(*r) for r in rows))


def push_row(first: str, second: str, id_results: Mapping, ood_results: Mapping) -> str:
    """A policy under in-distribution and out-of-distribution pushes: success of each, FPC and coverage."""
    return (f"| {first} | {second} | {fmt(id_results['survival_rate'], pct=True)} | "
            f"{fmt(ood_results['survival_rate'], pct=True)} | {fmt(id_results.get('fpc_mm'))} | "
            f"{fmt(id_results.get('coverage_mm'))} |")


PUSH_COLUMNS = ("Success ID (%) ↑", "Success OOD (%) ↑", "FPC (mm) ↓", "Coverage (mm) ↓")


def baselines_table(rows: Iterable[tuple[str, str, Mapping, Mapping]]) -> str:
    """(method, beta, id results, ood results) per row."""
    return _table(("Method", "Beta", *PUSH_COLUMNS), (push_row(*r) for r in rows))


def ablation_table(rows: Iterable[tuple[str, str, Mapping, Mapping]]) -> str:
    """(noise level, action horizon, id results, ood results) per row."""
    return _table(("Noise level", "Horizon", *PUSH_COLUMNS), (push_row(*r) for r in rows))


def tracking_row(method: str, clip_set: str, clips: Iterable[str], r: Mapping) -> str:
    return "| " + " | ".join([method, f"{clip_set}: {', '.join(clips)}", *_tracking_cells(r)]) + " |"


def tracking_table(rows: Iterable[tuple[str, str, Iterable[str], Mapping]]) -> str:
    """(method, clip set, its clips, results) per row."""
    return _table(("Method", "Clips", *TRACKING_COLUMNS), (tracking_row(*r) for r in rows))


def network_row(net: tuple[int, int, int], bench: Mapping, r: Mapping) -> str:
    """A network size: ``bench`` as ``report_bench.network_bench`` measures it, ``r`` its
    tracking results."""
    return (f"| {net[0]}, {net[1]} + {net[2]} | {bench['parameters'] / 1e6:.2f} M | "
            f"{bench['samples_per_s']:,.0f} | {bench['final_loss']:.4f} | {bench['ms_per_action']:.2f} | "
            f"{fmt(r['success_rate'], pct=True)} | {fmt(r['mpjpe_mm'])} | {fmt(r['g_mpjpe_mm'])} |")


def network_sizes_table(rows: Iterable[tuple[tuple[int, int, int], Mapping, Mapping]]) -> str:
    """(network, its bench, its tracking results) per row."""
    return _table(("Network (emb, encoder + decoder layers)", "Parameters", "Training samples/s (2 cores)",
                   "Final training loss ↓", "ms per action (1 core, DDIM 3) ↓", "Success (%) ↑", "E_mpjpe ↓",
                   "E_g-mpjpe ↓"), (network_row(*r) for r in rows))


def prompt_row(prompt: str, r: Mapping, mlp: Mapping, captions: Collection[str]) -> str:
    """A prompt's PDP results ``r`` and MLP results ``mlp``; ``captions``: the training
    captions of its clip (a prompt not among them is marked *)."""
    judged = ", ".join(f"{c} {n}" for c, n in sorted(r["judged"].items(), key=lambda kv: -kv[1]))
    taken = r.get("taken_as", prompt)
    return (f"| {prompt}{'' if prompt in captions else ' *'} | {'=' if taken == prompt else taken} | {r['clip']} | "
            f"{fmt(mlp.get('success_rate'), pct=True)} | {fmt(mlp.get('fall_rate'), pct=True)} | "
            f"{fmt(r['success_rate'], pct=True)} | {fmt(r['fall_rate'], pct=True)} | {judged} |")


def confusion_table(confusion: Mapping[str, Mapping[str, int]]) -> str:
    """Episodes per prompted clip (rows) and judged clip (columns)."""
    judged = sorted({j for row in confusion.values() for j in row})
    return _table(("prompted → judged", *judged),
                  (f"| {c} | " + " | ".join(str(row.get(j, 0)) for j in judged) + " |" for c, row in confusion.items()))


def _falls(result: Mapping) -> float | None:
    """The mean fall rate over a text evaluation's prompts (None where they hold none)."""
    rates = [v["fall_rate"] for v in result.get("prompts", {}).values() if v.get("fall_rate") is not None]
    return sum(rates) / len(rates) if rates else None


def text_to_motion_table(mlp: Mapping, pdp: Mapping, *, episodes: int, seconds: float,
                         captions: Mapping[str, Collection[str]]) -> str:
    """PDP vs MLP success per prompt (the text evaluations' results), and PDP's confusion
    matrix; ``captions``: each clip's training captions."""
    intro = (f"{episodes} episodes of {seconds:g} s per prompt (a one-shot clip's prompt lasts the clip's length, "
             "then the walking caption 1 s more), each from a random time of the walk clip; success = no fall and "
             "the judge (nearest library clip under subsequence DTW of character-frame joint positions) names the "
             "prompted clip (judged while the prompt lasts). Prompts "
             "marked * are not among the training captions; a prompt conditions the policies through its nearest "
             "training caption (text-embedding cosine), shown as \"taken as\".")
    rows = [prompt_row(p, r, mlp["prompts"].get(p, {}), captions.get(r["clip"], ())) for p, r in pdp["prompts"].items()]
    rows.append(f"| **all** | | | {fmt(mlp['success_rate'], pct=True)} | {fmt(_falls(mlp), pct=True)} | "
                f"{fmt(pdp['success_rate'], pct=True)} | {fmt(_falls(pdp), pct=True)} | |")
    table = _table(("Prompt", "Taken as", "Clip", "MLP success (%) ↑", "MLP falls (%) ↓", "PDP success (%) ↑",
                    "PDP falls (%) ↓", "PDP judged as"), rows)
    return "\n".join([intro, "", table, "", "PDP's confusion matrix (episodes; rows: the prompted clip, columns: "
                      "what the judge saw):", "", confusion_table(pdp["confusion"])])


def datasets_table(datasets: Mapping[str, Mapping]) -> str:
    """Rows and episodes of each dataset (by name), with its strategy and noise."""
    return _table(("dataset", "rows", "episodes", "strategy", "noise"),
                  (f"| {k} | {v['rows']:,} | {v['episodes']} | {v['strategy']} | {v['noise']} |"
                   for k, v in datasets.items()))
