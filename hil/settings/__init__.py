"""The config's sections other than the physical ones, at the ground floor: each a frozen dataclass
whose field defaults are the defaults (written once) and a reader that applies the rules.

    control   `control:`  strategy and its parameters (ControlConfig, STRATEGIES)
    can       `can:`      python-can bus, E2E thresholds, staleness (CanConfig)
    service   `service:`  the fixed-rate service: rate, clock, real time, watchdogs (ServiceConfig)
    drivers   `drivers:`  the drives' own watchdogs, limits, encoders (DriversConfig; played by firmware_sim)

They import only ``hil.schema`` and ``hil.errors`` (and python-can's list of interfaces), never a package
above (model, protocol, control, service), so ``hil.config`` composes them without a cycle and every
package above reads them. Each module's docstring documents its section; a test checks that those
documented values are the defaults.
"""
