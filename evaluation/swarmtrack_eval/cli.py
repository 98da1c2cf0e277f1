"""``python -m swarmtrack_eval``: run the paper's experiments, rebuild the report, write the scenarios.

    python -m swarmtrack_eval run [--quick] [--experiments tracking angle ...] [--scenario FILE ...]
        [--family N [--family-seed S]] [--backend onnx|classical] [--model PATH] [--seeds N [--first-seed S]]
        [--out results/]
    python -m swarmtrack_eval report [--results results/results.json] [--out results/] [--docs FILE]
    python -m swarmtrack_eval scenarios [--check]
    python -m swarmtrack_eval doctables [--check] [--section NAME ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .evaluate import DEFAULT_GATE_M, DEFAULT_WARMUP_FRAMES
from .experiments import EXPERIMENTS, QUICK, SCENARIO_DIR, stale_scenarios, write_scenarios
from .peers import PEER_NAMES

DEFAULT_BACKEND = "onnx"  # = run.DEFAULT_BACKEND (imported lazily there: it loads the services)


def _write_outputs(results: dict, out: Path, docs: Path | None, section: str = "") -> None:
    from . import doctables, plots, report

    out.mkdir(parents=True, exist_ok=True)
    report.write_json(results, out / "results.json")
    results = json.loads((out / "results.json").read_text())  # the saved form: NaN -> null, as `report` reads it
    report.write_csv(results, out / "results.csv")
    text = report.markdown(results)
    (out / "results.md").write_text(text)
    made = plots.all_plots(results, out)
    if docs is not None:
        doctables.write_results_section(docs, text, section)
    print(text)
    print(f"wrote {out / 'results.json'}, results.csv, results.md and {len(made)} plots"
          + (f"; updated {docs}" if docs else ""))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m swarmtrack_eval", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run the experiments through the real services over the bus")
    run.add_argument("--quick", action="store_true",
                     help=f"the CI form: {', '.join(QUICK)} only, one scenario each, 100 frames")
    run.add_argument("--experiments", nargs="+", choices=sorted(EXPERIMENTS), default=None,
                     help="default: all of them, or none where --scenario or --family is given")
    run.add_argument("--scenario", nargs="+", type=Path, default=[], metavar="FILE",
                     help="any scenario YAML, each scored as an experiment of its own, peers side by side")
    run.add_argument("--family", type=int, default=0, metavar="N",
                     help="also run N members of the randomised scenario family (family.py), their YAMLs written "
                          "into OUT/family_scenarios/, peers side by side and summarised over the members")
    run.add_argument("--family-seed", type=int, default=1, metavar="S", help="the family's seed (default 1)")
    run.add_argument("--backend", choices=("onnx", "classical"), default=DEFAULT_BACKEND,
                     help="the detector: onnx (default, the shipped model: what the services run) or classical "
                          "(the paper's contour detection)")
    run.add_argument("--model", type=Path, default=None, help="another ONNX model (with --backend onnx)")
    run.add_argument("--seeds", type=int, default=1,
                     help="run every scenario with N seeds (its file's seed and the N-1 next ones); the tables "
                          "show mean ± std over the seeds")
    run.add_argument("--first-seed", type=int, default=None, metavar="S",
                     help="with --seeds: seeds S, S+1, ... instead of each file's own and the next ones "
                          "(seeds no setting was chosen on)")
    run.add_argument("--out", type=Path, default=Path("results"))
    run.add_argument("--frames", type=int, default=None, help="frames per scenario (default 200, quick 100)")
    run.add_argument("--speed", type=float, default=0.0,
                     help="camera speed: 0 (default) sends every frame as fast as the pipeline takes it (lossless, "
                          "so the scores do not depend on the machine's load); 1 = real time, dropping frames "
                          "that find the detector busy")
    run.add_argument("--gate", type=float, default=DEFAULT_GATE_M, help="match gate in metres")
    run.add_argument("--warmup", type=int, default=DEFAULT_WARMUP_FRAMES, help="first tracked frames not scored")
    run.add_argument("--peers", nargs="+", choices=PEER_NAMES, default=list(PEER_NAMES))
    run.add_argument("--docs", type=Path, default=None, help="also update the results section of this Markdown file")
    run.add_argument("--docs-section", default="", metavar="NAME",
                     help="which results section of --docs: between <!-- results:NAME:begin/end --> "
                          "(default: <!-- results:begin/end -->)")
    run.add_argument("--workdir", type=Path, default=None, help="service logs (default: a new temporary folder)")

    rep = sub.add_parser("report", help="rebuild tables and plots from a saved results.json")
    rep.add_argument("--results", type=Path, default=Path("results/results.json"))
    rep.add_argument("--out", type=Path, default=None, help="default: the folder of --results")
    rep.add_argument("--docs", type=Path, default=None)
    rep.add_argument("--docs-section", default="", metavar="NAME")

    scen = sub.add_parser("scenarios", help=f"write the experiment scenario files into {SCENARIO_DIR}")
    scen.add_argument("--check", action="store_true", help="only check that the committed files are current")

    tables = sub.add_parser("doctables", help="write the documents' tables from the committed results files")
    tables.add_argument("--check", action="store_true",
                        help="write nothing; fail, naming each section, where a document differs")
    tables.add_argument("--section", nargs="+", default=None, metavar="NAME",
                        help="only these sections (default: all; names as --check prints them)")

    args = parser.parse_args(argv)
    if args.command == "doctables":
        from . import doctables

        return doctables.main(args.check, args.section)
    if args.command == "scenarios":
        if args.check:
            stale = stale_scenarios()
            if stale:
                print(f"out of date: {', '.join(stale)}; run `python -m swarmtrack_eval scenarios`", file=sys.stderr)
                return 1
            print("scenario files are current")
            return 0
        for path in write_scenarios():
            print(path)
        return 0
    if args.command == "report":
        results = json.loads(args.results.read_text())
        _write_outputs(results, args.out or args.results.parent, args.docs, args.docs_section)
        return 0

    from .run import run_experiments

    if args.model is not None and args.backend != "onnx":
        parser.error("--model is an ONNX model: use it with --backend onnx")
    if args.model is not None and not args.model.is_file():
        parser.error(f"--model {args.model}: no such file")
    if args.seeds < 1:
        parser.error("--seeds must be at least 1")
    for path in args.scenario:
        if not path.is_file():
            parser.error(f"--scenario {path}: no such file")
    if args.family < 0 or args.family_seed < 0:
        parser.error("--family and --family-seed must not be negative")
    if args.first_seed is not None and args.first_seed < 0:
        parser.error("--first-seed must not be negative")
    if args.experiments is not None:
        experiments = args.experiments
    elif args.scenario or args.family:
        experiments = []
    else:
        experiments = list(QUICK) if args.quick else list(EXPERIMENTS)
    frames = args.frames or (100 if args.quick else 200)
    families = ()
    if args.family:
        from .family import family_experiment, write_family

        paths = write_family(args.family, args.family_seed, args.out / "family_scenarios")
        families = (family_experiment(paths, args.family_seed),)
    results = run_experiments(experiments, quick=args.quick, frames=frames, speed=args.speed,
                              peers=tuple(args.peers), gate_m=args.gate, warmup_frames=args.warmup,
                              workdir=args.workdir, scenarios=tuple(args.scenario), backend=args.backend,
                              model=args.model, seeds=args.seeds, first_seed=args.first_seed,
                              families=families)
    _write_outputs(results, args.out, args.docs, args.docs_section)
    return 0
