"""``EXP_DIR/report.md`` of ``s2c experiment``: Tables 2, S5, S6 and S7 shaped as in the supplement
(Table 2 / S6 with the Supp. S4.6 baselines RetrievAdapt and Sketch2Anim-INT next to ours), and with
``--source union`` the training-set Tables S1 (CORE4D-only baselines), S2 (the InterHuman test
split) and S4 (joint training of teacher and student).

Reads what the plan's steps wrote — each row's ``metrics.json`` (``s2c evaluate``), the
generation records (seconds per clip) and ``timings.json`` (training wall / CPU seconds) — and
writes ``report.md``, ``metrics.csv`` (every row, mean and std) and ``metrics.json`` (every row,
every seed). A figure over several seeds is mean ± std (sample std, ddof = 1); seed-free rows
(ground truth, VQ-VAE reconstruction) are single values.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sketch2colab.datasets.generated_shards import load_generation_records
from sketch2colab.datasets.shard_folder import atomic_write_json
from sketch2colab.pipelines.evaluation.evaluate_stage import protocol_notes
from sketch2colab.pipelines.evaluation.report import COLUMNS, EXTRA_COLUMNS, Value, markdown_table, write_csv
from sketch2colab.pipelines.experiment_stage import (BASELINES, RECON, STUDENT, TEACHER, UNION, ExperimentOptions, Row,
                                                     generated_rows, main_dataset, not_run_rows,
                                                     variant_key)

GROUND_TRUTH = "ground truth"
# Table 2 / S6 rows: row key -> the training stage whose wall / CPU seconds Table S6 shows (a
# baseline's key is its stage) ...
MAIN_STAGES = {RECON: "vqvae", **{stage: stage for stage in BASELINES.values()}, TEACHER: "teacher",
               STUDENT: "student"}
# ... and what that time covers where it is not the whole model.
TRAINED_PART = {STUDENT: " (student only)", "sketch2anim-int": " (controls only; frozen backbone: the teacher)"}
CALIBRATION = (("ece", "ECE (%) ↓", ""), ("brier", "Brier ↓", ""))
# Table S5's variants, in its order (names of experiment_stage's ablation dicts); the π-gate and
# the CTMC granularities are Table S7's.
S5_ROWS = ("w/o energy", "w/o CTMC", "w/o COLLAGE grounding", "w/o temporal bias", "parallel ControlNets",
           "trajectory-only route")
# Table S7's rows: its label -> the row name of this report (the S = 3 full row is the student).
S7_ROWS = {"No CTMC": "w/o CTMC", "3 (A/C/H)": "", "3 (A/C/H) w/o π-gate": "w/o π-gate",
           "2": "S = 2", "4": "S = 4", "5": "S = 5"}


def summarize(per_seed: Sequence[Mapping[str, float]]) -> dict[str, Value]:
    """Mean ± std over seeds of each key (a plain value for one seed; NaN seeds are skipped)."""
    keys = dict.fromkeys(k for row in per_seed for k in row)
    out: dict[str, Value] = {}
    for key in keys:
        values = np.array([row[key] for row in per_seed if key in row], np.float64)
        finite = values[np.isfinite(values)]
        if len(per_seed) == 1 or len(finite) <= 1:
            out[key] = float(finite[0]) if len(finite) else float("nan")
        else:
            out[key] = (float(finite.mean()), float(finite.std(ddof=1)))
    return out


def _aggregate(row: Row) -> tuple[dict, dict] | None:
    path = row.evaluation / "metrics.json"
    if not path.is_file():
        return None
    agg = json.loads(path.read_text())["aggregate"]
    mine = dict(agg[row.name])
    records = list(load_generation_records(row.generated))
    mine["seconds_per_clip"] = float(np.mean([r.seconds for r in records])) if records else float("nan")
    return mine, agg[GROUND_TRUTH]


def collect(opts: ExperimentOptions, dataset: str | None = None) -> tuple[dict[str, list[dict]], list[Row]]:
    """Per row name, the aggregate figures of each evaluated seed (ground truth first), and the rows,
    of the rows sampled on ``dataset``'s split (default: the main dataset's)."""
    dataset = dataset or main_dataset(opts).source
    rows = [r for r in generated_rows(opts) if r.dataset == dataset]
    per_row: dict[str, list[dict]] = {GROUND_TRUTH: []}
    for row in rows:
        found = _aggregate(row)
        if found is None:
            continue
        mine, truth = found
        per_row.setdefault(row.name, []).append(mine)
        if not per_row[GROUND_TRUTH]:
            per_row[GROUND_TRUTH].append(truth)
    return {k: v for k, v in per_row.items() if v}, rows


def _short(name: str, student: str) -> str:
    """Table S5's variant name: "(full)" for the student row, else the ablation's name."""
    if name == student:
        return "(full) " + name[name.index("("):] if "(" in name else "(full)"
    return name[len("Sketch2Colab "):] if name.startswith("Sketch2Colab ") else name


def _training_seconds(timings: Mapping[str, Mapping[str, float]], stage: str, clock: str = "wall_s") -> Value:
    """Mean ± std over seeds of the wall (or CPU) seconds of ``train <stage> (seed s)`` (or the one shared run)."""
    values = [v[clock] for k, v in timings.items() if k == f"train {stage}" or k.startswith(f"train {stage} (seed")]
    if not values:
        return float("nan")
    return float(values[0]) if len(values) == 1 else (float(np.mean(values)), float(np.std(values, ddof=1)))


def efficiency_table(rows: Sequence[Row], summary: Mapping[str, Mapping[str, Value]],
                     timings: Mapping[str, Mapping[str, float]]) -> str:
    """Table S6: sampler steps, seconds per clip on this machine, training wall seconds."""
    from sketch2colab.pipelines.evaluation.report import format_value

    lines = ["| Method | Sampler steps | Inf. time (s / clip, this machine) | Train time (s wall / s CPU, this machine) |",
             "|---|---|---|---|"]
    seen = set()
    for row in rows:
        if row.name in seen or row.name not in summary or row.key not in MAIN_STAGES:
            continue
        seen.add(row.name)
        stage, what = MAIN_STAGES[row.key], TRAINED_PART.get(row.key, "")
        steps = "encode + decode" if row.key == RECON else f"{row.steps} ({row.sampler.upper()})"
        lines.append(f"| {row.name} | {steps} | {format_value(summary[row.name].get('seconds_per_clip'), 3)} | "
                     f"{format_value(_training_seconds(timings, stage), 1)} / "
                     f"{format_value(_training_seconds(timings, stage, 'cpu_s'), 1)}{what} |")
    others = ", ".join(f"{s} {format_value(_training_seconds(timings, s), 1)} s"
                       for s in ("align", "ctmc", "surrogate", "evaluator"))
    return "\n".join(lines) + f"\n\nOther training stages (wall seconds): {others}."


def _s7_table(summary: Mapping[str, Mapping[str, Value]], student: str) -> str:
    rows = {}
    for label, name in S7_ROWS.items():
        key = student if not name else f"Sketch2Colab {name}"
        if key in summary:
            rows[label] = summary[key]
    return markdown_table(rows, COLUMNS + CALIBRATION, label="S") if rows else "(no Table S7 row was run)"


def _notes(opts: ExperimentOptions, summary: Mapping[str, Mapping[str, Value]]) -> list[str]:
    plain = {name: {k: v[0] if isinstance(v, tuple) else v for k, v in row.items()} for name, row in summary.items()}
    notes = protocol_notes(plain)
    trained = [name for name in BASELINES if name in summary]
    if trained and opts.source == UNION:
        notes.append(f"{' and '.join(trained)} in Table 2: trained on the CORE4D + InterHuman union (training_set "
                     f"= all; Sketch2Anim-INT on the Joint teacher), as the paper; the teacher and the student on "
                     f"CORE4D only. The VQ-VAE, aligner and evaluator are trained once, on the union.")
    elif trained:
        notes.append(f"{' and '.join(trained)}: trained on this experiment's one dataset ({opts.source}; "
                     f"training_set = all), not the paper's CORE4D + InterHuman union of Table 2.")
    missing = not_run_rows(opts)
    if missing:
        notes.append("Rows not run: " + "; ".join(f"{name} ({why})" for name, why in missing.items()) + ".")
    return notes


def _pick(summary: Mapping[str, Mapping[str, Value]], names: Sequence[str]) -> dict[str, Mapping[str, Value]]:
    return {n: summary[n] for n in dict.fromkeys(names) if n in summary}


def training_set_tables(opts: ExperimentOptions, summary: Mapping[str, Mapping[str, Value]], rows: Sequence[Row],
                        student: str, teacher: str) -> tuple[list[str], dict[str, list[dict]]]:
    """Tables S1, S2 and S4 of a ``--source union`` experiment (Markdown sections), and the
    InterHuman rows' figures per seed (:func:`collect`)."""
    per_row = collect(opts, "interhuman")[0]
    ih = {name: summarize(values) for name, values in per_row.items()}
    recon = next((r.name for r in rows if r.key == RECON), "")
    named = {r.key: r.name for r in rows}
    s1 = [GROUND_TRUTH, recon, *(named.get(variant_key("CORE4D-only", s), "") for s in BASELINES.values()),
          teacher, student]
    s4 = [GROUND_TRUTH, teacher, named.get(variant_key("Joint", TEACHER), ""), student,
          named.get(variant_key("Joint", STUDENT), "")]

    def table(rows_of: Mapping[str, Mapping[str, Value]]) -> str:  # more than the ground truth, or a line
        return markdown_table(rows_of, COLUMNS) if len(rows_of) > 1 else "(no row of this table was evaluated)"

    return [
        "## Table S1: CORE4D test, CORE4D-only training\n\n" + table(_pick(summary, s1)),
        "## Table S2: InterHuman test\n\n" + table(ih)
        + "\n\nCORE4D, zero-shot: trained on CORE4D only; InterHuman-only: trained on InterHuman only (the baselines "
          "too). Object and anchor columns do not apply (no objects).",
        "## Table S4: joint CORE4D + InterHuman training (CORE4D test)\n\n" + table(_pick(summary, s4)),
    ], per_row


def write_experiment_report(opts: ExperimentOptions, timings: Mapping[str, Mapping[str, float]],
                            plot_lines: Sequence[str]) -> str:
    """Write ``report.md``, ``metrics.csv`` and ``metrics.json`` into ``opts.out``; returns the Markdown."""
    out = Path(opts.out)
    per_row, rows = collect(opts)
    summary = {name: summarize(values) for name, values in per_row.items()}
    student = next((r.name for r in rows if r.key == STUDENT), "")
    teacher = next((r.name for r in rows if r.key == TEACHER), "")
    main_rows = [GROUND_TRUTH] + list(dict.fromkeys(r.name for r in rows if r.key in MAIN_STAGES))
    ablations = [student] + list(dict.fromkeys(r.name for r in rows if r.key.startswith(f"{STUDENT}-")))
    variants = list(dict.fromkeys(r.name for r in rows if "/" in r.key))
    s5_names = [student] + [f"Sketch2Colab {n}" for n in S5_ROWS]
    table2 = _pick(summary, main_rows)
    s5 = {_short(n, student): summary[n] for n in s5_names if n in summary}
    seeds = f"mean ± std over {opts.seeds} seeds" if opts.seeds > 1 else "one seed"
    tested = f"{main_dataset(opts).source} {opts.split} split" + (", InterHuman for Table S2" if opts.source == UNION
                                                                  else "")
    extra, ih_seeds = ([], {}) if opts.source != UNION else training_set_tables(opts, summary, rows, student, teacher)
    parts = [
        f"# Experiment report ({opts.config} config, {tested}, {seeds})",
        "## Table 2: main results\n\n" + markdown_table(table2, COLUMNS),
        *extra,
        "## Table S5: ablations (Average protocol)\n\n" + (markdown_table(s5, COLUMNS, label="Variant")
                                                           if len(s5) > 1 else "(no ablation row was run)"),
        "## Table S6: efficiency\n\n" + efficiency_table(rows, summary, timings),
        "## Table S7: CTMC state granularity\n\n" + _s7_table(summary, student),
        "## Further figures\n\n" + markdown_table({**table2, **_pick(summary, ablations[1:] + variants)},
                                                  EXTRA_COLUMNS),
        "## Plots\n\n" + "\n".join(plot_lines),
        "## Notes\n\n" + "\n".join(f"- {n}" for n in _notes(opts, summary)),
    ]
    text = "\n\n".join(parts) + "\n"
    (out / "report.md").write_text(text)
    per_seed = {**per_row, **{f"{name} [InterHuman test]": values for name, values in ih_seeds.items()}}
    everything = {name: summarize(values) for name, values in per_seed.items()}
    write_csv(out / "metrics.csv", everything)
    atomic_write_json(out / "metrics.json", {"summary": {k: {m: list(v) if isinstance(v, tuple) else v
                                                             for m, v in row.items()} for k, row in everything.items()},
                                             "per_seed": per_seed, "timings": dict(timings)})
    return text
