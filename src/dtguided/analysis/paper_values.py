"""The numbers of the paper's figures, read off by eye (shared/reference/paper-figure-values.md),
keyed by problem name and then method name.

Means over the authors' 100 unseeded runs; no intervals were published. Reading error: about
+-2 on cart pole and +-0.02 on the maze.
"""

#: The paper's figures that show each problem (named in the report's section of it).
PAPER_FIGURES = {"cartpole": "Fig. 2", "maze": "Figs. 3-5"}

#: Fig. 2, cart pole: return at episodes :data:`CURVE_EPISODES` (0, ~100 and ~200).
PAPER_CURVES = {
    "cartpole": {
        "dt": (42, 42, 43),
        "ppo": (22, 28, 45),
        "se-ppo": (21, 28, 75),
        "il-ppo": (24, 33, 88),
        "dt-ppo": (49, 77, 96),
    },
}
CURVE_EPISODES = (0, 100, 200)

#: Fig. 4: mean return over the 500 training episodes, by maze size.
PAPER_MEANS = {
    "maze": {
        "dt": {3: 0.77, 4: 0.41, 5: 0.22, 6: 0.02, 7: -0.30, 8: -0.48},
        "ppo": {3: 0.76, 4: 0.72, 5: 0.64, 6: 0.36, 7: -0.11, 8: -0.48},
        "tl-ppo": {3: 0.86, 4: 0.69, 5: 0.52, 6: 0.31, 7: 0.06, 8: -0.33},
        "se-ppo": {3: 0.75, 4: 0.75, 5: 0.71, 6: 0.34, 7: 0.00, 8: -0.37},
        "dt-ppo": {3: 0.89, 4: 0.83, 5: 0.78, 6: 0.62, 7: 0.23, 8: -0.14},
    },
}

#: The abstract's headline claims are relative gains of TREATMENT over BASELINE.
TREATMENT = "dt-ppo"
BASELINE = "ppo"
INITIAL_GAIN = 1.84  # "up to an 184% increase in accumulated reward during the initial phase"
CONVERGED_GAIN = 0.53  # "up to 53% more reward ... after reaching convergence in large mazes"
#: Where the "after convergence" claim applies: (problem, smallest variant), mazes m >= 6.
CONVERGED_CLAIM = ("maze", 6)
#: The cells the paper ran, which its claims are about: cart pole and the mazes 3..8.
PAPER_CELLS = frozenset({("cartpole", None), *(("maze", m) for m in range(3, 9))})
