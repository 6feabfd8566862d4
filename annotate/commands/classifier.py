"""``annotate classifier``: train, evaluate and label data for the quality classifier.

    annotate classifier train LABELS.csv --workdir W --out MODEL_DIR [--folds K] [--target-precision P]
    annotate classifier eval MODEL_DIR --workdir W LABELS.csv
    annotate classifier labels --from-gt GT_ROOT --workdir W --out labels.csv [--auc3-min 80 --delta-min 99]
    annotate classifier review W --out review.html   (the page of ``annotate report``)

Features come from the workdir's ``quality`` manifest (run the quality stage, e.g. without a model, first).
LABELS.csv has a header with ``clip_id`` and ``label`` (1/0, good/bad, true/false) and optionally
``split`` (train/test): train uses the rows not marked test, eval the test rows (all rows when no split).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from annotate.commands.common import add_workdir, workdir_of

log = logging.getLogger(__name__)

_TRUE, _FALSE = {"1", "good", "true", "yes", "accept"}, {"0", "bad", "false", "no", "reject"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("classifier", help="train / evaluate the quality classifier, make labels, review clips")
    cs = p.add_subparsers(dest="classifier_command", metavar="ACTION", required=True)
    t = cs.add_parser("train", help="cross-validate and train the ensemble on labelled clips of a workdir")
    t.add_argument("labels")
    t.add_argument("--workdir", "-w", required=True)
    t.add_argument("--out", required=True, help="model directory to write")
    t.add_argument("--folds", type=int, default=5)
    t.add_argument("--target-precision", type=float, default=None, help="pick the threshold reaching it")
    t.add_argument("--rule", choices=("mean", "vote"), default="mean")
    t.add_argument("--votes", type=int, default=2)
    t.add_argument("--trees", type=int, default=200)
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=train)
    e = cs.add_parser("eval", help="precision / recall / ROC-AUC of a model on labelled clips")
    e.add_argument("model_dir")
    e.add_argument("labels")
    e.add_argument("--workdir", "-w", required=True)
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=evaluate)
    lab = cs.add_parser("labels", help="labels from ground truth: good when camera AUC@3 and depth δ pass")
    lab.add_argument("--from-gt", required=True, dest="gt_root")
    lab.add_argument("--workdir", "-w", required=True)
    lab.add_argument("--out", required=True)
    lab.add_argument("--auc3-min", type=float, default=80.0, help="camera AUC@3 (percent) a good clip reaches")
    lab.add_argument("--delta-min", type=float, default=99.0, help="depth δ<1.25 (percent) a good clip reaches")
    lab.set_defaults(func=labels)
    c = cs.add_parser(
        "corpus",
        help="build (or extend) the labelled corpus of real pipeline outputs on clips with ground truth",
        description="Render synthetic clips (every preset, many seeds, frame counts, sizes, encodes) and link "
        "frame subsets of the real cases with GT, run the pipeline up to quality on them, label each clip from "
        "its GT (good: AUC@30, AUC@3 and delta<1.25 reach the minimums) and write OUT/corpus.parquet. "
        "Rerunning resumes: clips in the table are kept, finished stages skipped.",
    )
    c.add_argument("out", type=Path, metavar="OUT")
    c.add_argument("--per-preset", type=int, default=22, help="synthetic clips per preset (default 22)")
    c.add_argument("--no-real", action="store_true", help="leave out the real cases")
    c.add_argument("--shared", type=Path, default=None, help="folder of the real cases (default ../shared/data)")
    c.add_argument("--limit", type=int, default=None, help="run at most this many new clips")
    c.add_argument("--batch", type=int, default=12, help="clips per batch (the table is rewritten after each)")
    c.add_argument("--workers", "-j", type=int, default=1, help="local worker processes (0: this process)")
    c.add_argument("--perturbed", type=int, default=0, help="also add this many perturbed GT copies per clip")
    c.add_argument("--default-only", action="store_true", help="run the default variant only (not the lenient one)")
    c.add_argument("--auc30-min", type=float, default=95.0)
    c.add_argument("--auc3-min", type=float, default=60.0)
    c.add_argument("--delta-min", type=float, default=99.0)
    c.set_defaults(func=corpus)
    f = cs.add_parser(
        "fit",
        help="train the per-kind ensembles on a corpus table, evaluate leave-one-source-out, write the model card",
    )
    f.add_argument("corpus", type=Path, help="corpus.parquet (annotate classifier corpus)")
    f.add_argument("--out", type=Path, default=None, help="model directory (default: the shipped model's)")
    f.add_argument("--folds", type=int, default=5)
    f.add_argument("--target-precision", type=float, default=0.98, help="out-of-fold precision the threshold reaches")
    f.add_argument(
        "--min-recall", type=float, default=0.7, help="recall the threshold keeps at least (then the best precision)"
    )
    f.add_argument("--trees", type=int, default=200)
    f.add_argument("--augmented", action="store_true", help="train on the perturbed copies too")
    f.add_argument("--no-loso", action="store_true", help="skip the leave-one-source-out evaluation")
    f.add_argument("--doc", type=Path, default=None, help="splice the leave-one-source-out table into this file")
    f.add_argument("--json", action="store_true")
    f.set_defaults(func=fit)
    r = cs.add_parser("review", help="the run report (annotate report): look at clips and label them")
    add_workdir(r)
    r.add_argument("--out", required=True)
    r.add_argument("--max-clips", type=int, default=200)
    r.set_defaults(func=review)


def read_labels(path: str | Path) -> list[tuple[str, int, str | None]]:
    """(clip_id, label, split) rows of a labels CSV."""
    from annotate.cli import CLIError

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    if not rows or "clip_id" not in rows[0] or "label" not in rows[0]:
        raise CLIError(f"{path}: needs a header with clip_id and label columns")
    out = []
    for i, row in enumerate(rows, start=2):
        value = (row["label"] or "").strip().lower()
        if value not in _TRUE | _FALSE:
            raise CLIError(f"{path}:{i}: label {row['label']!r} is not one of 1/0, good/bad, true/false")
        split = (row.get("split") or "").strip().lower() or None
        out.append((row["clip_id"].strip(), int(value in _TRUE), split))
    return out


def quality_rows(workdir: str | Path) -> dict[str, dict[str, Any]]:
    """{clip_id: current quality manifest row}."""
    from annotate.cli import CLIError
    from manifests.inspect import current_rows, stages_in

    workdir = Path(workdir)
    if "quality" not in stages_in(workdir):
        raise CLIError(f"{workdir} has no quality rows; run the quality stage first (it needs no model)")
    return {r["clip_id"]: r for r in current_rows(workdir, "quality").to_pylist()}


def _match(clip_id: str, rows: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    if clip_id in rows:
        return rows[clip_id]
    hits = [k for k in rows if k.startswith(clip_id)]
    return rows[hits[0]] if len(hits) == 1 else None


def _tables(labels: list[tuple[str, int, str | None]], rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """{kind: (x, y, clip_ids)} of the labelled clips that have feature rows."""
    from classifiers.features import FEATURE_SCHEMA

    per: dict[str, tuple[list[np.ndarray], list[int], list[str]]] = {}
    missing = 0
    for clip_id, label, _ in labels:
        row = _match(clip_id, rows)
        if row is None or row.get("status") == "failed":
            missing += 1
            continue
        xs, ys, ids = per.setdefault(row.get("scene_kind") or "static", ([], [], []))
        xs.append(FEATURE_SCHEMA.vector(row))
        ys.append(label)
        ids.append(row["clip_id"])
    if missing:
        log.warning("%d labelled clip(s) have no quality row in the workdir; skipped", missing)
    return {k: (np.stack(x), np.array(y), ids) for k, (x, y, ids) in per.items()}


def train(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from classifiers.ensemble import EnsembleConfig
    from classifiers.io import save_model
    from classifiers.training import train_model

    labels = [lab for lab in read_labels(args.labels) if lab[2] != "test"]
    tables = {}
    for kind, (x, y, _) in _tables(labels, quality_rows(args.workdir)).items():
        counts = np.bincount(y, minlength=2)
        if counts.min() < 2:
            log.warning("%s: %d good / %d bad clips; need >= 2 of each, no %s model", kind, counts[1], counts[0], kind)
            continue
        tables[kind] = (x, y)
    if not tables:
        raise CLIError("no scene kind has at least two good and two bad labelled clips")
    cfg = EnsembleConfig(rule=args.rule, votes=args.votes, n_estimators=args.trees)
    model, reports = train_model(tables, cfg, folds=args.folds, target_precision=args.target_precision)
    model.metadata["labels"] = str(Path(args.labels).resolve())
    model.metadata["workdir"] = str(Path(args.workdir).resolve())
    save_model(model, args.out)
    summary = {k: {**r.to_dict(), "threshold_used": model.ensembles[k].config.threshold} for k, r in reports.items()}
    if args.json:
        print(json.dumps(summary))
        return 0
    for kind, r in reports.items():
        print(f"{kind}: {r.n} clips ({r.positives} good), {r.folds}-fold CV")
        for name, m in r.metrics.items():
            print(f"  {name:<14} precision {m['precision']:.3f}  recall {m['recall']:.3f}  ROC-AUC {_f(m['roc_auc'])}")
        print(f"  threshold {model.ensembles[kind].config.threshold:.3f}")
    print(f"model written to {args.out}")
    return 0


def _f(v: float | None) -> str:
    return "n/a" if v is None or math.isnan(v) else f"{v:.3f}"


def evaluate(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from classifiers.features import SchemaMismatchError
    from classifiers.io import ModelFormatError, load_model
    from classifiers.training import binary_metrics

    try:
        model = load_model(args.model_dir)
    except (SchemaMismatchError, ModelFormatError) as exc:
        raise CLIError(str(exc)) from exc
    labels = read_labels(args.labels)
    if any(s == "test" for _, _, s in labels):
        labels = [lab for lab in labels if lab[2] == "test"]
    out: dict[str, Any] = {}
    for kind, (x, y, _) in _tables(labels, quality_rows(args.workdir)).items():
        if kind not in model.ensembles:
            log.warning("model has no %s ensemble; %d clips not evaluated", kind, len(y))
            continue
        ens = model.ensembles[kind]
        scores = ens.score(x)
        out[kind] = {"n": len(y), "positives": int(y.sum()), **binary_metrics(y, scores, ens.accept_scores(scores))}
    if args.json:
        print(json.dumps(out))
        return 0
    for kind, m in out.items():
        print(
            f"{kind}: {m['n']} clips ({m['positives']} good)  precision {m['precision']:.3f}  "
            f"recall {m['recall']:.3f}  ROC-AUC {_f(m['roc_auc'])}"
        )
    return 0


def labels(args: argparse.Namespace) -> int:
    from annotate.evaluation.workdir import evaluate_workdir

    n_good = n = 0
    with open(args.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["clip_id", "label", "auc3", "delta125"])
        for outcome, m in evaluate_workdir(args.workdir, args.gt_root):
            if m.auc3 is None:
                continue  # no GT for this clip, or too few frames to score cameras
            good = m.auc3 >= args.auc3_min and (m.delta125 is None or m.delta125 >= args.delta_min)
            w.writerow([outcome.clip_id, int(good), f"{m.auc3:.3f}", "" if m.delta125 is None else f"{m.delta125:.3f}"])
            n, n_good = n + 1, n_good + int(good)
    print(f"{n} clips labelled ({n_good} good) -> {args.out}")
    return 0


def review(args: argparse.Namespace) -> int:
    """The run report (``annotate report``): every clip, with good / bad buttons on those with features."""
    from annotate.commands.report import default_gt, make_report

    workdir = workdir_of(args)
    quality_rows(workdir)  # a clear error when there is nothing to label
    page, n = make_report(workdir, Path(args.out), default_gt(workdir), args.max_clips, title=f"clip review: {workdir}")
    print(f"{n} clips -> {page}")
    return 0


def default_shared() -> Path:
    """The real cases' folder: $ANNOTATE_SHARED_DATA, else ../shared/data beside the working directory."""
    import os

    return Path(os.environ.get("ANNOTATE_SHARED_DATA", Path.cwd().parent / "shared" / "data"))


def corpus(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.qcorpus.augment import add_perturbed
    from annotate.qcorpus.build import build_corpus
    from annotate.qcorpus.label import LabelRule
    from annotate.qcorpus.plan import CorpusPlan
    from annotate.runner.driver import WorkdirLocked

    try:
        variants = ("default",) if args.default_only else ("default", "lenient")
        plan = CorpusPlan(per_preset=args.per_preset, real=not args.no_real, variants=variants)
        rule = LabelRule(args.auc30_min, args.auc3_min, args.delta_min)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    import signal

    from annotate.commands.run import _terminate

    previous = signal.signal(signal.SIGTERM, _terminate)  # SIGTERM like Ctrl-C: the worker pool is closed
    try:
        s = build_corpus(
            args.out, plan, args.shared or default_shared(), workers=args.workers, batch=args.batch,
            limit=args.limit, rule=rule,
        )  # fmt: skip
    except WorkdirLocked as exc:
        raise CLIError(str(exc)) from exc
    finally:
        signal.signal(signal.SIGTERM, previous)
    if args.perturbed:
        n = add_perturbed(args.out, args.perturbed)
        print(f"{n} perturbed copies in the table")
    print(
        f"corpus {args.out}: {s.clips} of {s.planned} planned clips; {s.rows} rows over the variants ({s.kept} kept, "
        f"{s.ran} run in {s.seconds:.0f} s), {s.reconstructed} reconstructed and labelled, {s.bad} bad"
    )
    return 0


def fit(args: argparse.Namespace) -> int:
    import shlex
    import sys

    from annotate import benchdoc
    from annotate.cli import CLIError
    from annotate.qcorpus.build import LENIENT_TOML, PIPELINE_TOML
    from annotate.qcorpus.card import SECTION, loso_tables, model_card
    from annotate.qcorpus.fit import corpus_counts, fit_corpus
    from annotate.qcorpus.table import read_corpus
    from classifiers.ensemble import EnsembleConfig
    from classifiers.features import FEATURE_SCHEMA
    from classifiers.io import DEFAULT_MODEL_DIR, save_model
    from classifiers.training import OperatingPoint

    command = (
        "annotate classifier " + " ".join(shlex.quote(a) for a in sys.argv[sys.argv.index("fit") :])
        if "fit" in sys.argv
        else "annotate classifier fit"
    )
    run_info = benchdoc.capture(command, args.doc)
    rows = read_corpus(args.corpus)
    if not rows:
        raise CLIError(f"{args.corpus}: no corpus table (annotate classifier corpus writes it)")
    cfg = EnsembleConfig(n_estimators=args.trees)
    try:
        point = OperatingPoint(args.target_precision, args.min_recall)
        result = fit_corpus(rows, cfg, args.folds, point, args.augmented, loso=not args.no_loso)
    except ValueError as exc:
        raise CLIError(str(exc)) from exc
    out = args.out or DEFAULT_MODEL_DIR
    counts = corpus_counts(rows)
    corpus_dir = args.corpus.resolve().parent
    build_log = corpus_dir / "build.jsonl"
    build_seconds = (
        sum(json.loads(line)["seconds"] for line in build_log.read_text().splitlines()) if build_log.is_file() else 0.0
    )
    plan = json.loads((corpus_dir / "plan.json").read_text()) if (corpus_dir / "plan.json").is_file() else {}
    context = {
        "command": command,
        "corpus": args.corpus.name,
        "build_seconds": build_seconds,
        "pipeline": " ".join(line for line in PIPELINE_TOML.splitlines() if line and not line.startswith("#")),
        "lenient": " ".join(line for line in LENIENT_TOML[len(PIPELINE_TOML) :].splitlines() if line),
        "rule": plan.get("label_rule", {"auc30_min": 95.0, "auc3_min": 60.0, "delta_min": 99.0}),
        "augmented": args.augmented,
        "schema_version": FEATURE_SCHEMA.version,
    }
    loso = {pop: {"sources": [r.to_dict() for r in rs], "total": t.to_dict()} for pop, (rs, t) in result.loso.items()}
    result.model.metadata.update(corpus=counts, loso={pop: v["total"] for pop, v in loso.items()})
    save_model(result.model, out)
    (Path(out) / "model_card.md").write_text(model_card(result, counts, context))
    if args.doc is not None and result.loso:
        a = counts["all"]
        corpus = (
            f"`make classifier` builds the corpus, then runs this command. Corpus: {counts['clips']} clips, "
            f"{a['rows']} rows over the variants, {a['labelled']} reconstructed and labelled ({a['bad']} bad); built "
            f"in {build_seconds / 3600:.1f} h of wall time with one worker."
        )
        benchdoc.write(args.doc, SECTION, run_info, corpus, loso_tables(result))
    if args.json:
        print(json.dumps({
            "counts": counts,
            "cv": {k: r.to_dict() for k, r in result.reports.items()},
            "thresholds": {k: e.config.threshold for k, e in result.model.ensembles.items()},
            "loso": loso,
        }, default=float))  # fmt: skip
        return 0
    for kind, rep in result.reports.items():
        m = rep.metrics["ensemble"]
        print(
            f"{kind} ({result.training[kind]} rows): {rep.n} clips ({rep.positives} good), {rep.folds}-fold grouped CV, "
            f"ROC-AUC {_f(m['roc_auc'])}, threshold {result.model.ensembles[kind].config.threshold:.3f}"
        )
    if result.loso:
        print(loso_tables(result))
    print(f"model written to {out} (model_card.md beside it)")
    return 0
