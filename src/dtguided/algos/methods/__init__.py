"""The registered methods, one module each; importing this package registers them in the
paper's legend order. A new method is one more module here and one more import below (or a
``register_method`` call from the user's own code)."""

from dtguided.algos.methods import dt, ppo, tl_ppo, se_ppo, il_ppo, dt_ppo  # noqa: F401, I001
