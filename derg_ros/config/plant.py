"""Which plant is flown: the paper's (``paper``) or one of drone-models' identified
Crazyflies (``drone_models:first_principles:cf2x_L250``), and the constants of the
second from the library's own parameter files (:mod:`derg_ros.core.identified_plant`).

The library is an optional dependency (``pip install derg_ros[plants]``). It is not
imported: it refuses to load into a process that has imported scipy without
``SCIPY_ARRAY_API=1``, which would change scipy for the whole process. Its parameter
files are read where it is installed, merged as its ``load_params`` merges them (the
model's own file over the physical one). ``test/test_identified_plant.py`` checks the
constants and the dynamics against the library's functions in a process of its own.
"""

from __future__ import annotations

import importlib.util
import tomllib
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import yaml

from derg_ros.core.checks import ConfigError
from derg_ros.core.identified_plant import (
    PLANT_ARM,
    PLANT_DRAG,
    PLANT_GRAVITY,
    PLANT_INERTIA,
    PLANT_MASS,
    PLANT_MIXING,
    PLANT_PROP_INERTIA,
    PLANT_ROTOR,
    PLANT_RPM2THRUST,
    PLANT_RPM2TORQUE,
    PLANT_SIZE,
    PLANT_U_MAX,
    PLANT_U_MIN,
    PLANT_VOLT2RPM,
    identified_rk4_step,
)
from derg_ros.core.model import rk4_step
from derg_ros.core.params import VehicleParams

PAPER_PLANT = 'paper'
"""The default plant: the paper's model (3)-(6), the one the design is made for."""
LIBRARY = 'drone_models'
"""The prefix of an identified plant's name."""
FLOWN_MODELS = ('first_principles',)
"""drone-models' models that can be flown here: the ones commanded motor by motor. Its
``so_rpy*`` models are fits of the on-board attitude loop, commanded in attitude and
thrust; the PSC (12)-(15) commands motors, so they have no place in this loop."""
PLANT_HELP = (f"'{PAPER_PLANT}' (the paper's model, the default) or "
              f"'{LIBRARY}:first_principles:CONFIGURATION' (an identified Crazyflie, e.g. "
              f"{LIBRARY}:first_principles:cf2x_L250; needs pip install derg_ros[plants])")
"""The command lines' help of ``--plant``."""


@dataclass(frozen=True)
class IdentifiedPlant:
    """An identified Crazyflie flown instead of the paper's model."""

    model: str
    """The library's model (``first_principles``)."""
    configuration: str
    """The library's configuration (``cf2x_L250``, ...)."""
    constants: np.ndarray
    """(PLANT_SIZE,) the constants of :mod:`derg_ros.core.identified_plant`."""
    rotor_lag: bool = True
    """Whether the rotors follow their commands with the identified lag (False: at once)."""

    @property
    def name(self) -> str:
        """The name ``--plant`` takes: ``drone_models:MODEL:CONFIGURATION``."""
        return f'{LIBRARY}:{self.model}:{self.configuration}'

    @property
    def u_limits(self) -> tuple[float, float]:
        """[U_min, U_max] [V]: the voltages of the identified thrust limits of a motor."""
        return float(self.constants[PLANT_U_MIN]), float(self.constants[PLANT_U_MAX])

    def hover_speed(self) -> float:
        """The rotor speed [rpm] at which four motors carry the weight m g."""
        c = self.constants
        return speed_of_thrust(c[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3],
                               c[PLANT_MASS] * c[PLANT_GRAVITY] / 4.0)


def flown_rk4_step(x: np.ndarray, voltages: np.ndarray, dt: float, *, vehicle: VehicleParams,
                   mixer: np.ndarray, plant: IdentifiedPlant | None,
                   rotors: np.ndarray) -> np.ndarray:
    """One RK4 step of ``dt`` [s] of the vehicles flown, states x (N, 12) under commanded
    ``voltages`` (N, 4): the paper's model (``vehicle``, ``mixer``; ``plant`` None) or the
    identified ``plant``, whose rotor speeds ``rotors`` (N, 4) [rpm] are updated in place
    (sim_world's and the virtual Crazyflies' physics)."""
    if plant is None:
        return rk4_step(x, voltages, dt, vehicle, mixer)
    return identified_rk4_step(x, rotors, voltages, dt, plant.constants,
                               rotor_lag=plant.rotor_lag)


def rotor_start(plant: IdentifiedPlant | None) -> float:
    """The rotor speed [rpm] a vehicle starts at, at rest: the identified plant's hover
    speed (0 for the paper's model, which has no rotor state)."""
    return 0.0 if plant is None else plant.hover_speed()


def speed_of_thrust(coefficients: np.ndarray, thrust: float) -> float:
    """The rotor speed Omega [rpm] >= 0 of c_0 + c_1 Omega + c_2 Omega^2 = ``thrust`` [N]
    (the larger root; c_2 > 0)."""
    c0, c1, c2 = (float(c) for c in coefficients)
    return (-c1 + np.sqrt(c1 * c1 - 4.0 * c2 * (c0 - thrust))) / (2.0 * c2)


def library_root() -> Path:
    """Where drone-models is installed (found, not imported); refused when it is not."""
    spec = importlib.util.find_spec(LIBRARY)
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError(f'--plant {LIBRARY}:... needs the {LIBRARY} package: '
                          'pip install derg_ros[plants] (or requirements.txt)')
    return Path(list(spec.submodule_search_locations)[0])


def library_files(model: str) -> tuple[dict, dict]:
    """The installed library's physical parameter file and ``model``'s own, read."""
    root = library_root()
    return (tomllib.loads((root / 'data' / 'params.toml').read_text()),
            tomllib.loads((root / model / 'params.toml').read_text()))


def library_configurations(model: str = 'first_principles') -> tuple[str, ...]:
    """The configurations the installed library has parameters for, for ``model``."""
    physical, own = library_files(model)
    return tuple(name for name in physical if name in own)


def library_parameters(model: str, configuration: str) -> dict:
    """The library's parameters of ``configuration`` for ``model``: its physical file
    with the model's own file over it (its ``load_params``, without importing it)."""
    library_root()                                    # refused first when not installed
    if model not in FLOWN_MODELS:
        known = ', '.join(FLOWN_MODELS)
        raise ConfigError(f"--plant: {LIBRARY} model '{model}' cannot be flown here (it is "
                          f'not commanded motor by motor); flown models: {known}')
    physical, own = library_files(model)
    if configuration not in physical or configuration not in own:
        known = ', '.join(library_configurations(model))
        raise ConfigError(f"--plant: {LIBRARY} has no configuration '{configuration}' for "
                          f'{model}; it has: {known}')
    return physical[configuration] | own[configuration]


def diagonal_of(matrix: list, what: str) -> np.ndarray:
    """The diagonal of a (3, 3) matrix of the library's files; refused when it is not
    diagonal (the compiled model takes diagonal inertia and drag)."""
    m = np.asarray(matrix, dtype=float)
    if m.shape != (3, 3) or np.any(m != np.diag(np.diag(m))):
        raise ConfigError(f'--plant: the {what} matrix is not diagonal: {m.tolist()}')
    return np.diag(m).copy()


def plant_constants(params: dict) -> np.ndarray:
    """The constants vector of :mod:`derg_ros.core.identified_plant` of the library's
    ``params``. The voltage limits are those of the identified thrust limits per motor
    (``thrust_min``, ``thrust_max`` [N]) through the rotor-speed maps."""
    c = np.zeros(PLANT_SIZE)
    gravity = np.asarray(params['gravity_vec'], dtype=float)
    if gravity[0] != 0.0 or gravity[1] != 0.0 or not gravity[2] < 0.0:
        raise ConfigError(f'--plant: gravity {gravity.tolist()} is not (0, 0, -g)')
    c[PLANT_MASS], c[PLANT_GRAVITY] = float(params['mass']), -gravity[2]
    c[PLANT_INERTIA:PLANT_INERTIA + 3] = diagonal_of(params['J'], 'inertia')
    c[PLANT_ARM], c[PLANT_PROP_INERTIA] = float(params['L']), float(params['prop_inertia'])
    c[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3] = params['rpm2thrust']
    c[PLANT_RPM2TORQUE:PLANT_RPM2TORQUE + 3] = params['rpm2torque']
    c[PLANT_DRAG:PLANT_DRAG + 3] = diagonal_of(params['drag_matrix'], 'drag')
    c[PLANT_ROTOR:PLANT_ROTOR + 4] = params['rotor_dyn_coef']
    a0, a1 = (float(a) for a in params['vmotor2rpm'])
    c[PLANT_VOLT2RPM:PLANT_VOLT2RPM + 2] = a0, a1
    thrust_map = c[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3]
    c[PLANT_U_MIN] = (speed_of_thrust(thrust_map, float(params['thrust_min'])) - a0) / a1
    c[PLANT_U_MAX] = (speed_of_thrust(thrust_map, float(params['thrust_max'])) - a0) / a1
    mixing = np.asarray(params['mixing_matrix'], dtype=float)
    if mixing.shape != (3, 4):
        raise ConfigError(f'--plant: the mixing matrix has shape {mixing.shape}, not (3, 4)')
    c[PLANT_MIXING:PLANT_MIXING + 12] = mixing.ravel()
    return c


@cache
def flown_plant(text: str) -> IdentifiedPlant | None:
    """:func:`parse_plant` of a campaign's ``plant`` name, parsed once per process (each
    batch of a campaign asks for it)."""
    return parse_plant(text)


def parse_plant(text: str | None, *, rotor_lag: bool = True) -> IdentifiedPlant | None:
    """``--plant``'s value: None for the paper's plant, else the identified plant named
    ``drone_models:MODEL:CONFIGURATION``. A name of another form, a model that cannot be
    flown or a configuration the library does not have is refused in one line."""
    if text is None or text == PAPER_PLANT:
        return None
    parts = text.split(':')
    if len(parts) != 3 or parts[0] != LIBRARY or not all(parts):
        raise ConfigError(f"--plant '{text}': expected {PLANT_HELP}")
    _, model, configuration = parts
    constants = plant_constants(library_parameters(model, configuration))
    return IdentifiedPlant(model, configuration, constants, rotor_lag=rotor_lag)


IDENTIFIED_DIR = 'identified'
"""The folder of config/ that holds the design models of identified Crazyflies."""


def identified_vehicle_path(configuration: str) -> Path:
    """config/identified/CONFIGURATION.yaml: the design model of an identified Crazyflie
    (``derg_design --identified``)."""
    from derg_ros.config.files import config_dir
    return config_dir() / IDENTIFIED_DIR / f'{configuration}.yaml'


def identified_vehicle(plant: IdentifiedPlant, *, radius: float) -> VehicleParams:
    """The paper's vehicle model (3)-(6) of an identified plant, for a design of its own:
    its mass, inertia, voltage limits and gravity as identified; the quadratic motor map
    U^2 -> thrust linearised at hover, K_T = F(U_h) / U_h^2 with U_h the voltage at which
    four motors carry m g (so the design's hover voltage is the plant's, and the PSC holds
    the height it is asked); K_tau = Q(Omega_h) / U_h^2 likewise for the yaw torque; the
    arm d = sqrt(2) L (the paper's (6) puts d / sqrt(2) where the library puts L).
    ``radius``: R_a [m] (the library has no collision radius). What is lost: the map's
    slope, dF/dU at hover, is 2 K_T U_h in the model and the plant's own in flight
    (:func:`hover_slopes`); rotor lag and drag are outside the model."""
    c = plant.constants
    speed = plant.hover_speed()
    u_hover = (speed - c[PLANT_VOLT2RPM]) / c[PLANT_VOLT2RPM + 1]
    thrust = c[PLANT_MASS] * c[PLANT_GRAVITY] / 4.0
    torque = float(np.polyval(c[PLANT_RPM2TORQUE:PLANT_RPM2TORQUE + 3][::-1], speed))
    low, high = plant.u_limits
    return VehicleParams(mass=float(c[PLANT_MASS]),
                         inertia=c[PLANT_INERTIA:PLANT_INERTIA + 3].copy(),
                         thrust_constant=float(thrust / u_hover ** 2),
                         torque_constant=float(torque / u_hover ** 2),
                         arm_length=float(np.sqrt(2.0) * c[PLANT_ARM]), radius=float(radius),
                         motor_voltage_min=low, motor_voltage_max=high,
                         gravity=float(c[PLANT_GRAVITY]))


def hover_slopes(plant: IdentifiedPlant, vehicle: VehicleParams) -> tuple[float, float]:
    """dF/dU [N/V] of one motor at the hover voltage: the plant's own (through its
    rotor-speed maps) and the model's 2 K_T U_h of :func:`identified_vehicle`."""
    c = plant.constants
    speed = plant.hover_speed()
    thrust_map = c[PLANT_RPM2THRUST:PLANT_RPM2THRUST + 3]
    plant_slope = (thrust_map[1] + 2.0 * thrust_map[2] * speed) * c[PLANT_VOLT2RPM + 1]
    return float(plant_slope), float(2.0 * vehicle.thrust_constant * vehicle.hover_voltage)


def identified_vehicle_file(plant: IdentifiedPlant, *, gains_from: Path) -> str:
    """A vehicle file (config/crazyflie.yaml's form) of :func:`identified_vehicle`, with
    the PSC gains and R_a of ``gains_from`` and the plant it was made from."""
    from derg_ros.config.vehicle import load_vehicle_config
    vehicle0, gains = load_vehicle_config(gains_from)
    v = identified_vehicle(plant, radius=vehicle0.radius)
    model, design = hover_slopes(plant, v)
    lines = [
        f"# The paper's model of drone-models' {plant.configuration} ({plant.name}),",
        '# made by derg_design --identified (derg_ros.config.plant.identified_vehicle):',
        '# mass, inertia, voltage limits (the identified thrust limits) as identified; K_T and',
        "# K_tau from the motor maps at hover; d = sqrt(2) L. The map's slope at hover is",
        f'# {model:.5f} N/V on the plant against {design:.5f} N/V in this model.',
        f'# PSC gains and R_a: {gains_from.name}.',
        '']
    data = {'fileversion': 1, 'identified': plant.name, 'vehicle': {
        'mass': v.mass, 'inertia': [float(j) for j in v.inertia],
        'thrust_constant': v.thrust_constant, 'torque_constant': v.torque_constant,
        'arm_length': v.arm_length, 'radius': v.radius,
        'motor_voltage_min': v.motor_voltage_min, 'motor_voltage_max': v.motor_voltage_max,
        'gravity': v.gravity}, 'control': {
        'k_p': gains.k_p, 'k_d': gains.k_d, 'k_r': [float(k) for k in gains.k_r],
        'k_omega': [float(k) for k in gains.k_omega]}}
    return '\n'.join(lines)[:-1] + '\n' + yaml.safe_dump(data, sort_keys=False)


def check_plant_matches(vehicle_file: Path | None, plant: IdentifiedPlant | None) -> None:
    """Refuse, in one line, a vehicle file made from one identified plant
    (``identified:``) flown on another plant."""
    if vehicle_file is None:
        return
    from derg_ros.config.files import load_yaml
    made_from = load_yaml(vehicle_file).get('identified')
    flown = PAPER_PLANT if plant is None else plant.name
    if made_from is not None and made_from != flown:
        raise ConfigError(f'{vehicle_file.name} is the design model of {made_from}; it is '
                          f'flown on {flown}: pass --plant {made_from} (or another vehicle)')
