"""The ``dtguided`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from dtguided.algos.agents import AGENTS
from dtguided.algos.train import TrainingError
from dtguided.experiments.presets import PRESETS
from dtguided.experiments.problems import ENVS


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _maze_size(text: str) -> int:
    from dtguided.envs.maze import MAX_MAZE_SIZE

    value = int(text)
    if not 2 <= value <= MAX_MAZE_SIZE:
        raise argparse.ArgumentTypeError(f"must be in 2..{MAX_MAZE_SIZE}, got {value}")
    return value


def _temperature(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dtguided",
        description="Decision-Theory-guided deep RL: PPO whose logits add w * log p_DT(a|s).",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    train = commands.add_parser(
        "train",
        help="train one agent on one problem over many seeds",
        description="Train one agent over N seeds (vmapped into one program) for E episodes each, "
        "then print the mean return over the first and last 50 episodes with 95%% bootstrap CIs.",
    )
    train.add_argument("--env", choices=ENVS, default="cartpole", help="problem (default cartpole)")
    train.add_argument(
        "--maze-size", type=_maze_size, default=5, metavar="M", help="maze is M x M (default 5)"
    )
    train.add_argument("--agent", choices=AGENTS, default="dt-ppo", help="agent (default dt-ppo)")
    train.add_argument(
        "--seeds",
        type=_positive_int,
        default=8,
        metavar="N",
        help="number of independent runs, seeds FIRST..FIRST+N-1 (default 8)",
    )
    train.add_argument(
        "--first-seed",
        type=_nonnegative_int,
        default=0,
        metavar="FIRST",
        help="first seed (default 0)",
    )
    train.add_argument(
        "--episodes",
        type=_positive_int,
        default=500,
        metavar="E",
        help="training episodes per run (default 500, as in the paper)",
    )
    train.add_argument(
        "--preset",
        choices=PRESETS,
        default="paper",
        help="paper (default): the paper's text; original-code: what the authors' code did "
        "(docs/presets.md)",
    )
    train.add_argument(
        "--temperature", type=_temperature, metavar="T", help="p_DT = softmax(U/T) (preset: 0.5)"
    )
    train.add_argument(
        "--prior",
        choices=("softmax", "linear"),
        help="utility-to-probability rule (preset: softmax; original-code maze: linear)",
    )
    train.add_argument(
        "--schedule",
        choices=("linear", "exponential", "constant", "per-call"),
        help="guidance weight schedule (preset: linear; original-code: per-call)",
    )
    train.add_argument(
        "--decay-steps",
        type=_positive_int,
        metavar="STEPS",
        help="linear: steps to reach w=0; exponential: half-life (default 10000)",
    )
    train.add_argument(
        "--dt-action",
        choices=("sample", "argmax"),
        help="how the DT agent alone picks actions (preset: sample; original-code cart pole: "
        "argmax)",
    )
    train.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write episodes.csv and run.json here (default: write nothing)",
    )
    train.set_defaults(handler=_train, parser=train)

    reproduce = commands.add_parser(
        "reproduce",
        help="run the paper's experiment grid into a results store, then write figures and report",
        description="Run the paper's grid (cart pole and mazes, every agent) into a DuckDB store "
        "in --out, resuming where a previous run of the same command stopped, then draw the "
        "figures and write report.md / report.html.",
    )
    reproduce.add_argument(
        "--scale",
        choices=("quick", "full"),
        default="quick",
        help="quick (default): 4 seeds, 100 episodes, m = 3 and 5, about 2 "
        "minutes; full: the paper's 100 seeds, 500 episodes, m = 3..8",
    )
    reproduce.add_argument(
        "--preset",
        choices=(*PRESETS, "both"),
        default="paper",
        help="paper (default), original-code, or both",
    )
    reproduce.add_argument(
        "--seeds", type=_positive_int, metavar="N", help="override the scale's number of seeds"
    )
    reproduce.add_argument(
        "--episodes", type=_positive_int, metavar="E", help="override the scale's episodes per run"
    )
    reproduce.add_argument(
        "--sizes",
        type=_sizes,
        metavar="SIZES",
        help="maze sizes, e.g. 3-8 or 3,5 (override the scale's)",
    )
    reproduce.add_argument(
        "--agents",
        type=_agents,
        metavar="AGENTS",
        help=f"comma-separated subset of {','.join(AGENTS)}",
    )
    reproduce.add_argument(
        "--executor",
        choices=("local", "process", "ray"),
        default="local",
        help="local (default): every job in this process; process: a pool of worker processes, "
        "one per core (about 1.5x faster on 2 cores, same numbers); ray: Ray tasks on a local "
        "instance or the cluster at --address (pip install 'dtguided[ray]')",
    )
    reproduce.add_argument(
        "--address",
        metavar="ADDR",
        help="Ray cluster to join, e.g. auto or ray://host:10001 (default: start a local one)",
    )
    reproduce.add_argument(
        "--retries",
        type=_nonnegative_int,
        default=2,
        metavar="N",
        help="Ray: times a failed or lost task is run again before it is reported (default 2)",
    )
    reproduce.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="worker processes for --executor process (default: one per core)",
    )
    reproduce.add_argument(
        "--out",
        type=Path,
        default=Path("results"),
        metavar="DIR",
        help="results folder (default ./results)",
    )
    reproduce.set_defaults(handler=_reproduce, parser=reproduce)

    report = commands.add_parser(
        "report",
        help="redraw the figures and rewrite the report from a results store",
        description="Regenerate figures, report.md and report.html from DIR/results.duckdb "
        "without training.",
    )
    report.add_argument("dir", type=Path, metavar="DIR", help="a folder written by reproduce")
    report.set_defaults(handler=_report, parser=report)

    export = commands.add_parser(
        "export",
        help="write every stored episode with its run's settings as CSV or Parquet",
        description="Write DIR/episodes.csv or DIR/episodes.parquet: every episode joined with "
        "its run's env, maze size, agent, preset and seed.",
    )
    export.add_argument("dir", type=Path, metavar="DIR", help="destination folder")
    export.add_argument(
        "--store",
        type=Path,
        default=Path("results"),
        metavar="STORE",
        help="folder holding results.duckdb (default ./results)",
    )
    export.add_argument(
        "--format", choices=("csv", "parquet"), default="csv", help="file format (default csv)"
    )
    export.set_defaults(handler=_export, parser=export)
    return parser


def _sizes(text: str) -> tuple[int, ...]:
    from dtguided.experiments.grid import parse_sizes

    try:
        sizes = parse_sizes(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected sizes like 3-8 or 3,5; got {text!r}") from None
    for size in sizes:
        if not 3 <= size <= 16:
            raise argparse.ArgumentTypeError(f"maze sizes must be in 3..16, got {size}")
    return sizes


def _agents(text: str) -> tuple[str, ...]:
    agents = tuple(a for a in text.split(",") if a)
    for agent in agents:
        if agent not in AGENTS:
            raise argparse.ArgumentTypeError(
                f"unknown agent {agent!r}; expected some of {','.join(AGENTS)}"
            )
    return agents


def _reproduce(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from tqdm import tqdm

    from dtguided.analysis.report import write_report
    from dtguided.experiments.executors import GridJobError, ProcessExecutor, RayExecutor
    from dtguided.experiments.grid import count_cells, run_grid, scale_spec
    from dtguided.experiments.output import check_output_dir
    from dtguided.experiments.store import Store, StoreError

    presets = PRESETS if args.preset == "both" else (args.preset,)
    try:
        spec = scale_spec(args.scale, args.seeds, args.episodes, args.sizes, args.agents, presets)
        check_output_dir(args.out)
        args.out.mkdir(parents=True, exist_ok=True)
        store = Store(args.out)
    except (ValueError, StoreError) as error:
        parser.error(str(error))
    executor = None
    if args.executor == "process":
        executor = ProcessExecutor(args.workers)
    elif args.executor == "ray":
        try:
            import ray  # noqa: F401 (checked here for a clear message)
        except ImportError:
            parser.error("--executor ray needs Ray: pip install 'dtguided[ray]'")
        executor = RayExecutor(args.address, args.retries)
    total = count_cells(spec)
    print(
        f"grid: {total} cells, {len(spec.seeds)} seeds x {spec.episodes} episodes, "
        f"maze sizes {list(spec.sizes)}, presets {list(spec.presets)} -> {args.out}",
        file=sys.stderr,
    )
    bars: dict[str, tqdm] = {}
    with store, tqdm(total=total, unit="cell", desc="grid", file=sys.stderr) as grid:

        def on_cell(key, ran: bool) -> None:
            size = "" if key.maze_size is None else f" m={key.maze_size}"
            state = "stored" if ran else "already stored"
            print(f"{state}: {key.agent} on {key.env}{size} ({key.preset})", flush=True)
            grid.update(1)
            bar = bars.pop(f"{key.agent} on {key.env} ({key.preset})", None)
            if bar is not None:
                bar.close()

        def progress(name: str, done: int, episodes: int) -> None:
            if name not in bars:
                bars[name] = tqdm(
                    total=episodes,
                    unit="ep",
                    desc=name,
                    leave=False,
                    position=len(bars) + 1,
                    file=sys.stderr,
                )
            bars[name].update(done - bars[name].n)

        try:
            run_grid(spec, store, executor, on_cell, progress)
        except (TrainingError, GridJobError) as error:
            print(f"dtguided reproduce: error: {error} (finished cells are kept)", file=sys.stderr)
            return 1
    paths = write_report(args.out)
    print(f"wrote {', '.join(str(p) for p in paths)} and the figures in {args.out}")
    return 0


def _report(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.analysis.report import write_report
    from dtguided.experiments.store import StoreError

    try:
        paths = write_report(args.dir)
    except StoreError as error:
        parser.error(str(error))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def _export(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from dtguided.experiments.output import check_output_dir
    from dtguided.experiments.store import Store, StoreError

    try:
        check_output_dir(args.dir)
        with Store(args.store, read_only=True) as store:
            path = store.export(args.dir, args.format)
    except (ValueError, StoreError) as error:
        parser.error(str(error))
    print(f"wrote {path}")
    return 0


def _train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from tqdm import tqdm

    from dtguided.analysis.statistics import bootstrap_mean, phase_means
    from dtguided.experiments.output import check_output_dir, write_run
    from dtguided.experiments.presets import make_agent
    from dtguided.experiments.problems import make_problem
    from dtguided.experiments.runner import check_combination, run_cell
    from dtguided.guidance.priors import Prior
    from dtguided.guidance.schedules import GuidanceSchedule

    problem = make_problem(args.env, args.maze_size)
    try:
        check_combination(args.agent, problem)
        if args.out is not None:
            check_output_dir(args.out)
    except ValueError as error:
        parser.error(str(error))
    agent = make_agent(args.agent, problem, args.preset)
    prior = Prior(args.prior or agent.prior.kind, args.temperature or agent.prior.temperature)
    schedule = agent.schedule
    if args.schedule is not None or args.decay_steps is not None:
        schedule = GuidanceSchedule(
            args.schedule or schedule.kind, steps=args.decay_steps or schedule.steps
        )
    agent = replace(
        agent, prior=prior, schedule=schedule, dt_action=args.dt_action or agent.dt_action
    )
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    print(
        f"{args.agent} on {problem.name}: {len(seeds)} seeds x {args.episodes} episodes "
        "(compiling...)",
        file=sys.stderr,
    )
    with tqdm(total=args.episodes, unit="ep", desc="slowest run", file=sys.stderr) as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        try:
            cell = run_cell(
                problem.env, agent, seeds, problem.params_for(seeds), args.episodes, progress
            )
        except TrainingError as error:
            print(f"dtguided train: error: {error}", file=sys.stderr)
            return 1
    result = cell.result
    first, last = phase_means(result.returns)
    window = min(50, args.episodes)
    steps = int(result.env_steps.sum())
    print(f"\n{args.agent} on {problem.name}, {len(seeds)} seeds, mean return [95% CI]:")
    print(f"  first {window} episodes: {bootstrap_mean(first)}")
    print(f"  last {window} episodes:  {bootstrap_mean(last)}")
    print(
        f"  {steps} env steps in {result.train_seconds:.1f} s "
        f"({steps / result.train_seconds:,.0f} steps/s), compile {result.compile_seconds:.1f} s"
    )
    if args.out is not None:
        meta = {
            "env": args.env,
            "maze_size": problem.maze_size,
            "agent": args.agent,
            "preset": args.preset,
            "episodes": args.episodes,
            "config": agent.describe(),
            "pretrain_steps": cell.pretrain_steps.tolist(),
            **cell.notes,
        }
        write_run(args.out, seeds, result, meta)
        print(f"  wrote {args.out / 'episodes.csv'} and {args.out / 'run.json'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.handler(args, args.parser)


if __name__ == "__main__":
    sys.exit(main())
