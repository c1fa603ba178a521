"""The registered methods, one module each; importing this package registers them in the
paper's legend order. A new method is one more module here and one more import below (or a
``register_method`` call from the user's own code)."""

# The paper's methods in its legend order, then the other ways to inject a utility, then DQN.
from dtguided.algos.methods import dt, ppo, tl_ppo, se_ppo, il_ppo, dt_ppo  # noqa: F401, I001
from dtguided.algos.methods import pbrs_ppo, hurl_ppo, jsrl_ppo, kl_ppo  # noqa: F401
from dtguided.algos.methods import mask_ppo, bc_dt_ppo  # noqa: F401
from dtguided.algos.methods import dqn, dt_dqn  # noqa: F401
