"""The ``dtguided`` command line."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from dtguided.algos.agents import AGENTS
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
    return parser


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

        cell = run_cell(
            problem.env, agent, seeds, problem.params_for(seeds), args.episodes, progress
        )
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
    subparser = parser._subparsers._group_actions[0].choices[args.command]
    return _train(args, subparser)


if __name__ == "__main__":
    sys.exit(main())
