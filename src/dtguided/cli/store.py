"""The commands on a results store or its archive: ``report``, ``status``, ``export``,
``merge`` and ``migrate``."""

from __future__ import annotations

import argparse
import sys
from contextlib import ExitStack
from pathlib import Path

from dtguided.cli.arguments import (
    DEFAULT_OUT,
    add_grid_options,
    checked_variants,
    grid_spec,
    method_names_of,
    problem_names_of,
    sizes,
    variant_spec,
)


def add_store_commands(commands) -> None:
    from dtguided.studies import study_names

    report = commands.add_parser(
        "report",
        help="redraw the figures and rewrite the report from a results store",
        description="Regenerate figures, report.md and report.html from DIR/results.duckdb "
        "(or DIR's archive, DIR/cells/) without training; --study NAME: a committed study's, "
        "results/NAME/.",
    )
    where = report.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "dir", type=Path, nargs="?", metavar="DIR", help="a folder written by reproduce"
    )
    where.add_argument(
        "--study",
        choices=study_names(),
        help="a committed study: its report from results/STUDY/cells/, into results/STUDY/",
    )
    report.set_defaults(handler=_report, parser=report)
    export = commands.add_parser(
        "export",
        help="write every stored episode with its run's settings as CSV or Parquet, or the "
        "whole store as an archive",
        description="Write DIR/episodes.csv or DIR/episodes.parquet: every episode joined with "
        "its run's problem, variant, method, preset and seed. --format archive writes the whole "
        "store as DIR/cells/ instead: one folder per cell (cell.json and zstd Parquet files, "
        "about a tenth of the store's size), each written once, so that archiving a grown "
        "study into the same DIR adds only its new cells; 'dtguided merge', 'report' and "
        "'status' read DIR as a store.",
    )
    export.add_argument("dir", type=Path, metavar="DIR", help="destination folder")
    export.add_argument(
        "--store",
        type=Path,
        default=DEFAULT_OUT,
        metavar="STORE",
        help=f"folder holding results.duckdb (default ./{DEFAULT_OUT}, the main job's)",
    )
    export.add_argument(
        "--format",
        choices=("csv", "parquet", "archive"),
        default="csv",
        help="file format (default csv)",
    )
    export.set_defaults(handler=_export, parser=export)
    merge = commands.add_parser(
        "merge",
        help="gather the cells of other results stores into one",
        description="Copy into DIR/results.duckdb (created if needed) every cell of each "
        "SOURCE store that DIR lacks, with its runs, episodes, evaluations and saved agents: a "
        "study run in parts (on several machines, or resumed elsewhere) becomes one store for "
        "report and reproduce. --problems, --variants, --sizes and --agents copy only those "
        "cells (a study's cells reused by another, or all but those of a method to rerun). "
        "Two stores holding the same cell from different "
        "configurations, seeds or episodes are refused, and then nothing is merged.",
    )
    merge.add_argument("dir", type=Path, metavar="DIR", help="the folder of the merged store")
    merge.add_argument(
        "sources",
        type=Path,
        nargs="+",
        metavar="SOURCE",
        help="folders holding results.duckdb or an archive of one (export --format archive)",
    )
    merge.add_argument(
        "--problems",
        type=problem_names_of,
        metavar="NAMES",
        help="copy only the cells of these comma-separated problems (default: every cell)",
    )
    merge.add_argument(
        "--variants",
        type=variant_spec,
        action="append",
        metavar="NAME=VARIANTS",
        help="of problem NAME, copy only these variants, e.g. maze=5 (repeatable)",
    )
    merge.add_argument(
        "--sizes", type=sizes, metavar="SIZES", help="the same as --variants maze=SIZES"
    )
    merge.add_argument(
        "--agents",
        type=method_names_of,
        metavar="METHODS",
        help="copy only the cells of these comma-separated methods or arms (default: every method)",
    )
    merge.set_defaults(handler=_merge, parser=merge)
    migrate = commands.add_parser(
        "migrate",
        help="upgrade a results store written by an older dtguided, in place",
        description="Upgrade DIR/results.duckdb to this dtguided's schema (one transaction).",
    )
    migrate.add_argument("dir", type=Path, metavar="DIR", help="a folder holding results.duckdb")
    migrate.set_defaults(handler=_migrate, parser=migrate)
    status = commands.add_parser(
        "status",
        help="which stored cells are current, which stale (other code made them), which missing",
        description="List the cells of DIR's store (or archive) that the code at hand would "
        "make again (current) and those it would not (stale: an edited plugin, another "
        "engine, method or problem version), with what changed. With any of the grid's "
        "options (--study, --scale, --problems, ...: reproduce's, the full scale by default), "
        "also the cells of that grid that are missing.",
    )
    status.add_argument("dir", type=Path, metavar="DIR", help="a folder written by reproduce")
    add_grid_options(status, scale_default=None)
    status.set_defaults(handler=_status, parser=status)


def _report(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.analysis.report import write_report
    from dtguided.experiments.provenance import stale_in
    from dtguided.experiments.store import Store, StoreError, opened_source
    from dtguided.studies import report_sections

    folder = args.dir or Path("results") / args.study
    try:
        with opened_source(folder) as source:  # an archive restored once, for both
            paths = write_report(folder, source, report_sections())
            with Store(source, read_only=True) as store:
                stale = stale_in(store)
    except StoreError as error:
        parser.error(str(error))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    _warn_stale(folder, stale)
    return 0


def _warn_stale(folder: Path, stale: dict) -> None:
    """On stderr, how many of the store's cells other code made (their report is marked)."""
    if stale:
        print(
            f"warning: {len(stale)} cell(s) in {folder} were made by other code (the report's "
            f"'Stale cells'; 'dtguided status {folder}' lists them)",
            file=sys.stderr,
        )


def _export(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.experiments.output import check_output_dir
    from dtguided.experiments.provenance import stale_in
    from dtguided.experiments.store import CELLS_NAME, Store, StoreError

    try:
        check_output_dir(args.dir)
        with Store(args.store, read_only=True) as store:
            if args.format == "archive":
                done = store.archive(args.dir, stale=stale_in(store))
            else:
                path = store.export(args.dir, args.format)
    except (ValueError, StoreError) as error:
        parser.error(str(error))
    if args.format != "archive":
        print(f"wrote {path}")
        return 0
    cells = args.dir / CELLS_NAME
    print(f"wrote {len(done.written)} cell(s) in {cells} ({len(done.kept)} already there)")
    if done.refused:
        print(
            f"warning: kept {len(done.refused)} archived cell(s) that the store's copies, made "
            f"by other code, would have replaced ('dtguided status {args.store}' lists them): "
            + ", ".join(done.refused),
            file=sys.stderr,
        )
    return 0


def _merge(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.experiments.artifacts import copy_agents
    from dtguided.experiments.output import check_output_dir
    from dtguided.experiments.store import STORE_NAME, Store, StoreError, opened_source, selection

    target = args.dir / STORE_NAME
    created, made_dir = not target.exists(), not args.dir.exists()
    try:
        variants = checked_variants(args)
        with ExitStack() as sources:
            stores = [sources.enter_context(opened_source(source)) for source in args.sources]
            check_output_dir(args.dir)
            with Store(args.dir) as store:
                outcome = store.merge(stores, args.problems, variants, args.agents)
                chosen = store.cells(selection(args.problems, variants, args.agents))
                hashes = chosen["cell_hash"].tolist()
    except (ValueError, StoreError) as error:
        if created and args.dir.is_dir():  # nothing written: not even an empty store
            target.unlink(missing_ok=True)
            target.with_name(f"{STORE_NAME}.wal").unlink(missing_ok=True)
            if made_dir and args.dir.is_dir() and not any(args.dir.iterdir()):
                args.dir.rmdir()
        parser.error(str(error))
    for source, (copied, already) in zip(args.sources, outcome, strict=True):
        agents = copy_agents(source, args.dir, hashes)
        print(
            f"merged {len(copied)} cell(s) from {source} ({len(already)} already in "
            f"{args.dir}; {agents} agents file(s) copied)"
        )
    return 0


def _status(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.analysis.results import as_variant
    from dtguided.experiments.grid import plan
    from dtguided.experiments.jobs import cell_key
    from dtguided.experiments.provenance import stale_in
    from dtguided.experiments.store import Store, StoreError, cell_name, opened_source

    chosen = (
        "study",
        "scale",
        "preset",
        "seeds",
        "episodes",
        "problems",
        "variants",
        "sizes",
        "agents",
    )
    gridded = any(getattr(args, option) is not None for option in chosen)
    try:
        spec = grid_spec(args) if gridded else None
        with opened_source(args.dir) as folder, Store(folder, read_only=True) as store:
            cells, made_by, stale = store.cells(), store.provenances(), stale_in(store)
            missing = []
            if spec is not None:
                todo, _, _ = plan(spec, store)
                missing = [
                    key.name
                    for job in todo
                    for key in (cell_key(job, v) for v in job.pending)
                    if key.hash not in made_by
                ]
    except (ValueError, StoreError) as error:
        parser.error(str(error))
    names = {
        row.cell_hash: cell_name(row.problem, as_variant(row.variant), row.method, row.preset)
        for row in cells.itertuples()
    }
    print(
        f"{args.dir}: {len(names)} cell(s) stored: {len(names) - len(stale)} current, "
        f"{len(stale)} stale" + (f"; {len(missing)} of the grid missing" if gridded else "")
    )
    for cell_hash, changes in sorted(stale.items(), key=lambda item: names[item[0]]):
        print(f"  stale: {names[cell_hash]}: {'; '.join(changes)}")
    for name in missing:
        print(f"  missing: {name}")
    return 0


def _migrate(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.experiments.store import STORE_NAME, Store, StoreError

    if not (args.dir / STORE_NAME).is_file():
        parser.error(f"no results store at {str(args.dir / STORE_NAME)!r}")
    try:
        with Store(args.dir) as store:
            before = store.migrated_from
    except StoreError as error:
        parser.error(str(error))
    if before is None:
        print(f"{args.dir / STORE_NAME} is already at the current schema; nothing to do")
    else:
        print(f"migrated {args.dir / STORE_NAME} from schema version {before}")
    return 0
