"""Label-free adaptation on the project's own domain-shift benchmark: before and after, each round,
self-training against test-time adaptation, MA against N-MA.

    python benchmarks/adapt.py --shift runs/shift --seed 0 --out runs/adapt [--looks polygons camera] \
        [--arm baseline --synthetic default] [--models MA N-MA] [--lr-ratio R] [--footage long:10x150|train:160 [--rest-held-out]] \
        [--audit-refused] [KEY=VALUE ...]

Needs ``benchmarks/domain_shift.py``'s folders for the seed (its data, its shifted looks, its
MA and N-MA models of ``--arm``, default the baseline; ``--synthetic``: the labelled set mixed in,
default the default look's, ``randomized`` for an arm trained on randomised looks). For each shifted look, the look's test sequences are cut in
two: the first half is the unlabelled footage (its labels never trained on; compared only, as
``spacepose adapt`` reports them) and the second half the held-out test set; with ``--footage
long:NxF`` the footage is instead N long sequences of F frames of scenes no split holds (the demo's
held-out long sequences, ``long_footage``) restyled in the look, the scale ``spacepose adapt`` is
timed at, and the whole test split is held out; with ``--footage train:N`` it is the first N
sequences of the seed's training scenes restyled in the look (``train_footage``: the protocol of a
look whose training sequences are unlabelled and whose test sequences are held out), and the whole
test split is held out (``--rest-held-out``: the training scenes after the first N, never footage, a
second held-out set). Each model is
evaluated on the held-out sequences before, after self-training (``pipeline.adapt.adapt``: rounds of
``--steps`` steps mixing the pseudo-labels with the ``--synthetic`` set's training split, under
both guards) and after test-time adaptation (``pipeline.adapt.adapt_statistics``), with the cpu preset's four test-time
turns and annotated boxes, the in-domain test split alongside (adaptation should never leave a
look worse than before). Each change of PCK@10 comes with its 95 % interval over the held-out
sequences (``paired_change``: a sequence bootstrap, before and after paired), to tell a change from
the noise of which sequences were drawn; ``--audit-refused`` evaluates a round the guards refused
anyway, to see what each refusal decided between. Resumable: a finished adaptation (``adapt.json`` with
``kept``) or evaluation (``metrics.json``) is kept. ``--table`` prints the record's table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from spacepose.config import ConfigError
from spacepose.data import load_dataset
from spacepose.data.records import Dataset
from spacepose.pipeline.adapt import AdaptPlan, adapt, adapt_statistics
from spacepose.pipeline.evaluate import evaluate_model

MODELS = {"MA": "ma", "N-MA": "n-ma"}


def halves(look: Dataset) -> tuple[Dataset, Dataset]:
    """(footage, held-out): the look's test split cut in two, each as its own test split."""
    sequences = look.split("test")
    middle = len(sequences) // 2
    footage = dataclasses.replace(look, splits={"test": sequences[:middle]})
    held_out = dataclasses.replace(look, splits={"test": sequences[middle:]})
    return footage, held_out


def long_footage(root: Path, seed: int, look: str, sequences: int, frames: int) -> Dataset:
    """Unlabelled footage at the demo's scale: ``sequences`` long sequences of ``frames`` frames
    (the demo's held-out long sequences, ``pipeline.demo.generate_long_data``: seed + 500, scenes no
    split holds) restyled in ``look`` (its own seed + 500 draws), made when missing."""
    from spacepose.pipeline.demo import DemoPlan, generate_long_data
    from spacepose.synthetic.restyle import restyle_dataset

    folder = root / f"footage-long-{sequences}x{frames}"
    plan = DemoPlan(seed=seed, long_sequences=sequences, long_frames=frames)
    default = generate_long_data(folder, plan, progress=False)
    out = folder / "looks" / look
    if not (out / "dataset.json").exists():
        restyle_dataset(default, out, look, seed=seed + 500, splits=["test"], progress=False)
    return load_dataset(out)


def train_footage(root: Path, seed: int, look: str, sequences: int) -> tuple[Dataset, Dataset | None]:
    """(footage, rest): unlabelled footage of the look's training scenes: the default data's train
    split restyled in ``look`` (its own seed + 1000 draws, so not the test split's), its first
    ``sequences`` sequences as the footage's test split; the sequences after them (never footage)
    as ``rest``'s test split, None when there are none. Made when missing."""
    from spacepose.synthetic.restyle import restyle_dataset

    out = root / "footage-train" / "looks" / look
    if not (out / "dataset.json").exists():
        restyle_dataset(root / "default" / "data", out, look, seed=seed + 1000, splits=["train"], progress=False)
    restyled = load_dataset(out)
    train = restyled.split("train")
    if sequences > len(train):
        raise ValueError(f"--footage train:{sequences}: the train split of {out} has {len(train)} sequences")
    rest = dataclasses.replace(restyled, splits={"test": train[sequences:]}) if sequences < len(train) else None
    return dataclasses.replace(restyled, splits={"test": train[:sequences]}), rest


def paired_change(before: Path, after: Path, draws: int = 4000, seed: int = 0) -> dict[str, list[float]]:
    """The change of PCK@10 (points) and mean E_q (deg) from the evaluation folder ``before`` to
    ``after`` (their per_sequence.csv, the same sequences), each as [change, 2.5 %, 97.5 %]: the
    sequences resampled with replacement ``draws`` times, both evaluations together (paired), each
    sequence weighted by its labelled frames. Frames of one sequence are not independent, so the
    sequence is what is resampled."""
    import csv

    def read(folder: Path) -> dict[str, dict[str, str]]:
        with open(folder / "per_sequence.csv", newline="") as handle:
            return {row["sequence"]: row for row in csv.DictReader(handle)}

    first, second = read(before), read(after)
    if set(first) != set(second):
        raise ValueError(f"{before} and {after}: not the same sequences")
    names = sorted(first)
    weights = np.array([float(first[n]["labelled_frames"]) for n in names])
    picks = np.random.default_rng(seed).integers(0, len(names), size=(draws, len(names)))
    changes = {}
    for key, column in (("pck10", "pck10_pred"), ("e_q_deg", "e_q_deg")):
        change = np.array([float(second[n][column]) - float(first[n][column]) for n in names])
        resampled = (change[picks] * weights[picks]).sum(axis=1) / weights[picks].sum(axis=1)
        changes[key] = [float((change * weights).sum() / weights.sum()), *np.percentile(resampled, [2.5, 97.5]).tolist()]
    return changes


def evaluated(checkpoint: Path, dataset: Dataset, out: Path) -> dict:
    from spacepose.models.loading import load_model

    if not (out / "metrics.json").exists():
        model, cfg = load_model(checkpoint, torch.device("cpu"))
        evaluate_model(model, cfg, dataset, "test", out, device=torch.device("cpu"), overlays=0, progress=False)
    return json.loads((out / "metrics.json").read_text())["metrics"]


def adapted(mode: str, checkpoint: Path, footage: Dataset, synthetic: Dataset, out: Path, plan: AdaptPlan,
            overrides: list[str]) -> dict:
    record_path = out / "adapt.json"
    if record_path.exists() and "kept" in json.loads(record_path.read_text()) and (out / "adapted.pt").exists():
        return json.loads(record_path.read_text())
    t0 = time.monotonic()
    if mode == "tta":
        record = adapt_statistics(checkpoint, footage, "test", out, synthetic=synthetic, plan=plan, overrides=overrides)
    else:
        record = adapt(checkpoint, footage, "test", synthetic, out, plan, overrides=overrides, progress=False)
    record["benchmark_minutes"] = (time.monotonic() - t0) / 60
    record_path.write_text(json.dumps(record, indent=1) + "\n")
    return record


def footage_sets(root: Path, seed: int, look: str, footage_kind: str) -> tuple[Dataset, Dataset, Dataset | None]:
    """(footage, held-out, rest) of the look for ``footage_kind`` (``run_look``); rest: the look's
    training scenes after the footage's (train:N only), else None."""
    shifted = load_dataset(root / "looks" / look)
    if footage_kind == "halves":
        return (*halves(shifted), None)
    if footage_kind.startswith("train:"):
        footage, rest = train_footage(root, seed, look, parse_train(footage_kind))
        return footage, shifted, rest
    count, frames = parse_long(footage_kind)
    return long_footage(root, seed, look, count, frames), shifted, None


def changed_model(record: dict) -> bool:
    """Whether an adaptation kept a model other than its start (a round or the statistics kept)."""
    return any(entry.get("kept") for entry in record["rounds"][1:])


def after_rest(row: dict, mode: str, rest: Dataset, base: Path) -> None:
    """``row[mode]``'s metrics on the rest (``footage_sets``) and their change from before (the
    before metrics themselves, a change of 0, when the adaptation kept its start)."""
    entry = row[mode]
    if not changed_model(entry["record"]):
        entry["after_rest"], entry["change_rest"] = row["before_rest"], {"pck10": [0.0] * 3, "e_q_deg": [0.0] * 3}
        return
    entry["after_rest"] = evaluated(base / mode / "adapted.pt", rest, base / f"eval-{mode}-rest")
    entry["change_rest"] = paired_change(base / "eval-before-rest", base / f"eval-{mode}-rest")


def refused_round(row: dict, held_out: Dataset, in_domain: Dataset, base: Path) -> None:
    """``row["self-training"]["refused"]``: the round the guards refused, its checkpoint evaluated
    after the fact on the held-out and in-domain splits, with the paired changes from the model kept
    in its place (what the guard decided between); None when no round was refused."""
    entry = row["self-training"]
    refused = [e for e in entry["record"]["rounds"][1:] if e.get("kept") is False]
    if not refused:
        entry["refused"] = None
        return
    k, checkpoint = refused[-1]["round"], Path(refused[-1]["checkpoint"])
    found = {"round": k, "why": entry["record"].get("stopped", "")}
    for key, suffix, dataset in (("", "", held_out), ("_in_domain", "-in-domain", in_domain)):
        folder = base / f"eval-refused-round-{k}{suffix}"
        found[f"after{key}"] = evaluated(checkpoint, dataset, folder)
        found[f"change{key}"] = paired_change(base / f"eval-self-training{suffix}", folder)
    entry["refused"] = found


def run_look(shift: Path, seed: int, look: str, out: Path, plan: AdaptPlan, arm: str = "baseline",
             synthetic_set: str = "default", models: tuple[str, ...] = tuple(MODELS),
             overrides: list[str] | None = None, footage_kind: str = "halves", rest_held_out: bool = False,
             audit_refused: bool = False) -> list[dict]:
    """Each of ``models`` before and after adapting to ``look``. footage_kind: "halves" (the look's
    test split cut in two, ``halves``), "long:NxF" (``long_footage``) or "train:N" (``train_footage``);
    with either of the last two the whole test split is held out. ``rest_held_out`` (train:N): the
    look's training scenes after the footage's evaluated too, a second held-out set.
    ``audit_refused``: a refused round evaluated after the fact (``refused_round``)."""
    root = shift / f"seed{seed}"
    default = load_dataset(root / "default" / "data")
    synthetic = default if synthetic_set == "default" else load_dataset(root / synthetic_set / "data")
    in_domain = dataclasses.replace(default, splits={"test": default.split("test")})
    footage, held_out, rest = footage_sets(root, seed, look, footage_kind)
    rest = rest if rest_held_out else None
    rows = []
    for label, folder in ((label, MODELS[label]) for label in models):
        start = root / "arms" / arm / folder / "best.pt"
        base = out / f"seed{seed}" / arm / look / folder if arm != "baseline" else out / f"seed{seed}" / look / folder
        footage_name = footage_label(footage_kind, plan.footage_repeats, plan.max_view_spread_deg)
        if footage_name != "halves":
            named = footage_name.replace(":", "-").replace(" ", "-").replace("<=", "-le")
            base = base.parent / f"{folder}-{named}"
        row = {"seed": seed, "look": look, "model": label, "arm": arm, "synthetic": synthetic_set,
               "footage": footage_name,
               "before": evaluated(start, held_out, base / "eval-before"),
               "before_in_domain": evaluated(start, in_domain, base / "eval-before-in-domain")}
        if rest is not None:
            row["before_rest"] = evaluated(start, rest, base / "eval-before-rest")
        for mode in ("self-training", "tta"):
            record = adapted(mode, start, footage, synthetic, base / mode, plan, overrides or [])
            row[mode] = {"record": record, "after": evaluated(base / mode / "adapted.pt", held_out, base / f"eval-{mode}"),
                         "after_in_domain": evaluated(base / mode / "adapted.pt", in_domain,
                                                      base / f"eval-{mode}-in-domain"),
                         "change": paired_change(base / "eval-before", base / f"eval-{mode}")}
            if rest is not None:
                after_rest(row, mode, rest, base)
        if audit_refused:
            refused_round(row, held_out, in_domain, base)
        rows.append(row)
        print(f"[adapt] seed {seed} {look} {label} done", flush=True)
    return rows


def _cell(m: dict) -> str:
    return f"{m['pck10_pred']:.2f} / {m['e_q_deg']:.2f}"


def _interval(change: dict | None) -> str:
    """A paired change of PCK@10 with its 95 % interval (``paired_change``), "-" without one."""
    if not change:
        return "-"
    mean, low, high = change["pck10"]
    return f"{mean:+.2f} [{low:+.2f}, {high:+.2f}]"


def _rest(row: dict) -> str:
    if "before_rest" not in row:
        return "-"
    after = row["self-training"]["after_rest"]
    return f"{_cell(row['before_rest'])} -> {_cell(after)}, {_interval(row['self-training']['change_rest'])}"


def table(rows: list[dict]) -> str:
    lines = ["| seed | arm | look | model | before | self-training | tta | in-domain before / ST / tta | rounds kept (ST) | "
             "pseudo-label E_q before -> after (deg) | synthetic val PCK@10 per round (ST) | ST minutes | "
             "ST change of PCK@10 [95 %] | the rest of the training scenes: before -> ST, change [95 %] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        st = r["self-training"]["record"]
        kept = sum(1 for e in st["rounds"][1:] if e.get("kept"))
        errors = [e.get("pseudo_label_error") for e in st["rounds"]]
        shown = " -> ".join(f"{e['e_q_deg']:.1f}" for e in errors if e)
        synthetic = " -> ".join(f"{e['synthetic_val']['pck10']:.2f}" for e in st["rounds"] if e.get("synthetic_val")) or "-"
        in_domain = " / ".join(f"{m['pck10_pred']:.2f}" for m in (
            r["before_in_domain"], r["self-training"]["after_in_domain"], r["tta"]["after_in_domain"]))
        footage = "" if r.get("footage", "halves") == "halves" else f" ({r['footage']})"
        lines.append(f"| {r['seed']} | {r.get('arm', 'baseline')} | {r['look']}{footage} | {r['model']} | {_cell(r['before'])} | "
                     f"{_cell(r['self-training']['after'])} | {_cell(r['tta']['after'])} | {in_domain} | "
                     f"{kept} of {len(st['rounds']) - 1} | {shown} | {synthetic} | "
                     f"{st.get('benchmark_minutes', float('nan')):.1f} | {_interval(r['self-training'].get('change'))} | "
                     f"{_rest(r)} |")
    return "\n".join(lines) + "\n"


def refused_table(rows: list[dict]) -> str:
    """The refused rounds evaluated after the fact (``refused_round``), one line each."""
    lines = ["| seed | arm | look | footage | refused | why | held out: kept -> refused round, change [95 %] | "
             "in-domain: kept -> refused round, change [95 %] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        found = r["self-training"].get("refused")
        if not found:
            continue
        st = r["self-training"]
        why = found["why"].split(";")[0].removeprefix(f"round {found['round']} ")
        lines.append(f"| {r['seed']} | {r.get('arm', 'baseline')} | {r['look']} | {r.get('footage', 'halves')} | "
                     f"round {found['round']} | {why} | {_cell(st['after'])} -> {_cell(found['after'])}, "
                     f"{_interval(found['change'])} | {_cell(st['after_in_domain'])} -> "
                     f"{_cell(found['after_in_domain'])}, {_interval(found['change_in_domain'])} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def parse_long(kind: str) -> tuple[int, int]:
    """"long:NxF" -> (N sequences, F frames); ValueError naming what was expected otherwise."""
    try:
        prefix, size = kind.split(":")
        count, frames = (int(x) for x in size.split("x"))
    except ValueError:
        prefix, count, frames = "", 0, 0
    if prefix != "long" or count < 1 or frames < 16:
        raise ValueError(f"--footage {kind!r}: expected halves, long:NxF (N >= 1 sequences of F >= 16 frames) or "
                         "train:N")
    return count, frames


def parse_train(kind: str) -> int:
    """"train:N" -> N sequences; ValueError naming what was expected otherwise."""
    prefix, _, count = kind.partition(":")
    if prefix != "train" or not count.isdigit() or int(count) < 1:
        raise ValueError(f"--footage {kind!r}: expected halves, long:NxF or train:N (N >= 1 training sequences)")
    return int(count)


def check_footage(kind: str) -> None:
    """ValueError unless ``kind`` is halves, long:NxF or train:N."""
    if kind.startswith("train:"):
        parse_train(kind)
    elif kind != "halves":
        parse_long(kind)


def footage_label(kind: str, repeats: int, max_view_spread_deg: float | None = None) -> str:
    """A row's footage: its kind, how often each pseudo-labelled sequence repeats when not once, and
    the views' agreement its pseudo-labels need when one is set."""
    label = kind if repeats == 1 else f"{kind} x{repeats}"
    return label if max_view_spread_deg is None else f"{label} views<={max_view_spread_deg:g}"


def _key(row: dict) -> tuple:
    return row["seed"], row.get("arm", "baseline"), row["look"], row["model"], row.get("footage", "halves")


def complete(row: dict, rest: bool, audit: bool = False) -> bool:
    """Whether ``row`` has what this run records: both adaptations, the paired change (a row written
    before it is completed from its kept evaluations), with ``rest`` the rest of the training scenes,
    with ``audit`` the refused round evaluated after the fact."""
    st = row["self-training"]
    return ("tta" in row and "change" in st and (not rest or "before_rest" in row)
            and (not audit or "refused" in st))


def merged(results: Path, new: list[dict]) -> list[dict]:
    """``results`` re-read and joined by ``new`` (replacing rows of the same seed, arm, look and
    model), written back: another seed's run into the same folder keeps its rows."""
    rows = json.loads(results.read_text()) if results.exists() else []
    keys = {_key(r) for r in new}
    rows = [r for r in rows if _key(r) not in keys] + new
    results.parent.mkdir(parents=True, exist_ok=True)
    results.write_text(json.dumps(rows, indent=1) + "\n")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shift", type=Path, default=Path("runs/shift"), help="domain_shift.py's --out")
    parser.add_argument("--out", type=Path, default=Path("runs/adapt"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--looks", nargs="+", default=["polygons", "camera"])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--arm", default="baseline", help="domain_shift.py's arm whose models start (default baseline)")
    parser.add_argument("--synthetic", default="default", choices=("default", "randomized", "mixed"),
                        help="the labelled set mixed with the pseudo-labels (default: the default look's)")
    parser.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    parser.add_argument("--lr-ratio", type=float, default=None,
                        help="the rounds' rate over the checkpoint's fine-tuning rate (spacepose adapt --lr-ratio; "
                             "default AdaptPlan's; the records before it ran at 1)")
    parser.add_argument("--footage", default="halves",
                        help="the unlabelled footage: halves (the first half of the look's test sequences, the "
                             "second half held out) or long:NxF (N held-out long sequences of F frames restyled "
                             "in the look, e.g. long:10x150, the whole test split held out) or train:N (the first N "
                             "training scenes restyled in the look, the whole test split held out)")
    parser.add_argument("--footage-repeats", type=int, default=1,
                        help="times each pseudo-labelled sequence enters a round's training split (AdaptPlan)")
    parser.add_argument("--max-view-spread", type=float, default=None,
                        help="pseudo-labels only where the test-time views agree within this angle (deg; AdaptPlan)")
    parser.add_argument("--rest-held-out", action="store_true",
                        help="with --footage train:N, also evaluate on the look's training scenes after the first N "
                             "(never footage): a second held-out set")
    parser.add_argument("--audit-refused", action="store_true",
                        help="evaluate a round the guards refused after the fact, on the held-out and in-domain splits")
    parser.add_argument("--table", action="store_true", help="print the table of what is there")
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                        help="overrides of the self-training rounds (spacepose adapt's), e.g. track.sure_confidence=0.5")
    args = parser.parse_args(argv)
    results = args.out / "results.json"
    rows = json.loads(results.read_text()) if results.exists() else []
    if not args.table:
        lr_ratio = {} if args.lr_ratio is None else {"lr_ratio": args.lr_ratio}
        try:
            plan = AdaptPlan(rounds=args.rounds, steps=args.steps, seed=args.seed,
                             footage_repeats=args.footage_repeats, max_view_spread_deg=args.max_view_spread,
                             **lr_ratio)
            check_footage(args.footage)
        except (ConfigError, ValueError) as error:
            parser.error(str(error))
        footage = footage_label(args.footage, args.footage_repeats, args.max_view_spread)
        # A row rewritten keeps what it had: the rest's and the refused round's evaluations.
        same = [r for r in rows if r.get("footage", "halves") == footage and r["seed"] == args.seed]
        rest = args.footage.startswith("train:") and (args.rest_held_out or any("before_rest" in r for r in same))
        audit = args.audit_refused or any("refused" in r["self-training"] for r in same)
        done = {_key(r) for r in rows if complete(r, rest, audit)}
        for look in args.looks:
            missing = tuple(m for m in args.models if (args.seed, args.arm, look, m, footage) not in done)
            if missing:
                rows = merged(results, run_look(args.shift, args.seed, look, args.out, plan, args.arm, args.synthetic,
                                                missing, args.overrides, args.footage, rest, audit))
    print(table(rows) + refused_table(rows), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
