"""The registered problems, one module each; importing this package registers them: the
paper's two, and the Gymnax ones (usable with the extra ``dtguided[gymnax]``). A new problem is
one more module here and one more import below (or a ``register_problem`` call from the user's
own code)."""

# The paper's problems register first (the legend's order), then DoorKey, then the Gymnax ones.
import dtguided.problems.cartpole  # noqa: I001 (the order of registration)
import dtguided.problems.maze
import dtguided.problems.doorkey
import dtguided.problems.corrupted  # noqa: F401 (lets get_problem build NAME+KIND@LEVEL)
from dtguided.problems import (  # noqa: F401 (registers them)
    acrobot,
    breakout,
    catch,
    fourrooms,
    mountaincar,
)
from dtguided.problems.cartpole import cartpole_utility
from dtguided.problems.maze import EXIT_UTILITY, maze_utility, shortest_path_utility
from dtguided.problems.problem import (
    Problem,
    Variants,
    find_problem,
    get_problem,
    problem_names,
    register_problem,
)

__all__ = [
    "EXIT_UTILITY",
    "Problem",
    "Variants",
    "cartpole_utility",
    "find_problem",
    "get_problem",
    "maze_utility",
    "problem_names",
    "register_problem",
    "shortest_path_utility",
]
