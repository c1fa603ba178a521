"""``dtguided reproduce``: a study's grid into a results store, then its report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dtguided.algos.train import TrainingError
from dtguided.cli.arguments import (
    GridProgress,
    add_checkpoints_option,
    add_executor_options,
    add_grid_options,
    executor_of,
    fail,
    grid_spec,
    warn,
)


def add_reproduce(commands) -> None:
    reproduce = commands.add_parser(
        "reproduce",
        help="run the experiment grid into a results store, then write figures and report",
        description="Run the grid (by default the paper's: cart pole and mazes, every method) "
        "into a DuckDB store in --out, resuming where a previous run of the same command "
        "stopped, then draw the figures and write report.md / report.html.",
    )
    add_grid_options(reproduce)
    add_checkpoints_option(reproduce)
    reproduce.add_argument(
        "--no-networks",
        dest="networks",
        action="store_false",
        help="do not keep the runs' networks in DIR/agents/ (about 37 kB per run of a 64x64 "
        "MLP and checkpoint)",
    )
    reproduce.add_argument(
        "--no-report",
        dest="report",
        action="store_false",
        help="store the cells only, without the figures and report (a study run a cell at a "
        "time: 'dtguided report DIR' writes them once it is complete)",
    )
    reproduce.add_argument(
        "--keep-stale",
        action="store_true",
        help="keep stored cells that other code made (an edited plugin, a new engine or "
        "method version) instead of rerunning them; they stay marked stale "
        "('dtguided status DIR')",
    )
    add_executor_options(reproduce)
    reproduce.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="(default ./runs/STUDY-SCALE, e.g. ./runs/paper-quick; results/ holds the "
        "studies' committed results)",
    )
    reproduce.set_defaults(handler=_reproduce, parser=reproduce)


def _reproduce(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.analysis.report import write_report
    from dtguided.experiments.evaluation import run_probes
    from dtguided.experiments.executors import GridJobError
    from dtguided.experiments.grid import count_cells, run_grid
    from dtguided.experiments.output import check_output_dir
    from dtguided.experiments.store import Store, StoreError
    from dtguided.studies import get_study, report_sections

    args.out = args.out or Path("runs") / f"{args.study or 'paper'}-{args.scale}"
    study = get_study(args.study or "paper")
    try:
        if args.checkpoints is not None and not args.networks:
            raise ValueError("--checkpoints keeps networks: it cannot go with --no-networks")
        if args.networks and args.checkpoints is None:
            args.checkpoints = study.checkpoints
        spec = grid_spec(args)
        check_output_dir(args.out)
        args.out.mkdir(parents=True, exist_ok=True)
        store = Store(args.out)
    except (ValueError, StoreError) as error:
        parser.error(str(error))
    executor = executor_of(args, parser)
    if store.migrated_from is not None:
        print(f"migrated {store.file} from schema version {store.migrated_from}", file=sys.stderr)
    total = count_cells(spec)
    shown = ", ".join(
        name if v == (None,) else f"{name} {list(v)}" for name, v in spec.problems.items()
    )
    episodes = "episodes per cell" if spec.cell_episodes else f"{spec.episodes} episodes"
    print(
        f"grid: {total} cells, {len(spec.seeds)} seeds x {episodes}, {shown}, "
        f"presets {list(spec.presets)} -> {args.out}",
        file=sys.stderr,
    )
    bars = GridProgress(total)
    try:
        with store:
            run_grid(
                spec,
                store,
                executor,
                bars.on_cell,
                bars.progress,
                keep_networks=args.networks,
                checkpoints=args.checkpoints,
                keep_stale=args.keep_stale,
                on_stale=bars.on_stale(args.keep_stale),
                on_notice=warn,
            )
            if args.networks:
                run_probes(args.out, store, study.probes, lambda text: print(text, file=sys.stderr))
            elif study.probes:
                warn(f"--no-networks: the {study.name} study's probes of saved agents are skipped")
    except (ValueError, StoreError) as error:
        bars.close()
        fail(parser, str(error))
    except (TrainingError, GridJobError) as error:
        print(f"dtguided reproduce: error: {error} (finished cells are kept)", file=sys.stderr)
        return 1
    finally:
        bars.close()
    if not args.report:
        print(f"stored the cells in {args.out}; 'dtguided report {args.out}' writes the report")
        return 0
    paths = write_report(args.out, extra=report_sections())
    print(f"wrote {', '.join(str(p) for p in paths)} and the figures in {args.out}")
    return 0
