"""Controllers behind one interface (see hil.control.types): baseline, energy_shaping, predictive.

    from hil.control import make_strategy, Feedback, Reference
    p = Params.from_config(cfg)                    # hil.model: built once, passed down
    strat = make_strategy(cfg, dt=1e-3, p=p)       # the config's control.strategy
    cmd = strat.update(Feedback(w_m, w_f, w_o, i_clutch), Reference(w_ref), t)
    i_sp = clutch_map(cfg, p).current(cmd, slip)    # coupling (or torque) demand -> coil current

The loops that run a strategy: ``hil.sim.closed_loop`` (offline, on the model) and ``hil.service``.
"""

from hil.control.clutch_inverse import ClutchMap
from hil.control.factory import clutch_map, make_strategy
from hil.settings.control import STRATEGIES, ControlConfig
from hil.control.types import STATUSES, Command, Feedback, Reference, Strategy

__all__ = ["make_strategy", "clutch_map", "ClutchMap", "Feedback", "Reference", "Command",
           "Strategy", "STRATEGIES", "STATUSES", "ControlConfig"]
