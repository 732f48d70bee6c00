"""Table 2 as the paper gives it (section 8.5): its cells, settings and counts, the campaign's
parameters, and the stamp that makes two runs of one seed comparable."""

from __future__ import annotations

from dataclasses import dataclass, replace

from derg_ros.config.plant import PAPER_PLANT
from derg_ros.core.params import FILTERS, PEERS, ConstraintTuning, FilterParams
from derg_ros.core.verdicts import INSTABILITY_RULE

CELLS = ((0, 1), (5, 5), (13, 13), (21, 21), (28, 28), (32, 32), (34, 34))


SETTINGS = ('1a', '1b', '2a', '2b')
"""The paper's settings of Table 2."""
PEER_SETTINGS = tuple(p for p in PEERS if FilterParams(p).compiled)
"""The peers of :mod:`derg_ros.core.peers` flown on Table 2's worlds (issue 18): a setting named
for its filter, tuned as 2a (alpha = 0) where it reads the D-ERG's geometry. ORCA, which
is planar and runs in Python, is not one."""
ALL_SETTINGS = SETTINGS + PEER_SETTINGS
FILTER_SETTINGS = {'derg': ('2a', '2b'), 'nf': ('1a', '1b'),
                   **{name: (name,) for name in PEER_SETTINGS}}
"""The settings of each ``--filter`` of the campaigns (the filters with a compiled step)."""


def settings_of_filters(text: str) -> tuple[str, ...]:
    """The settings of comma-separated ``--filter`` names, in their order; ValueError for a
    name that is not a filter the campaigns fly."""
    names = [w.strip() for w in text.split(',') if w.strip()]
    planar = [w for w in names if w in FILTERS and w not in FILTER_SETTINGS]
    if planar:
        raise ValueError(f'--filter: {", ".join(planar)} is planar (RVO2): it is not in the '
                         '3-D campaigns (docs/peers.md); it flies the planar scenarios in '
                         'derg_sim and derg_run')
    unknown = [w for w in names if w not in FILTER_SETTINGS]
    if not names or unknown:
        raise ValueError(f'--filter: {", ".join(unknown) or repr(text)} is not one of '
                         f'{", ".join(FILTER_SETTINGS)}')
    return tuple(s for w in names for s in FILTER_SETTINGS[w])


SETTING_LABELS = {'1a': 'NF: Delta = 2.8', '1b': 'NF: Delta = 3.2',
                  '2a': 'D-ERG: alpha = 0', '2b': 'D-ERG: alpha = 0.05',
                  'cbf_si': 'CBF-QP, single int.', 'bvc': 'Buffered Voronoi',
                  'cbf_di': 'CBF-QP, double int.'}


PAPER_TABLE2 = {
    '1a': {'I': [0, 0, 0, 2, 2, 2, 1], 'C': [0, 1, 7, 33, 63, 89, 89], 'D': [0, 0, 0, 0, 1, 0, 0]},
    '1b': {'I': [0, 0, 3, 7, 29, 44, 47], 'C': [0, 2, 23, 60, 137, 162, 176],
           'D': [0, 0, 0, 0, 1, 0, 0]},
    '2a': {'I': [0] * 7, 'C': [0] * 7, 'D': [0, 0, 0, 0, 1, 0, 0]},
    '2b': {'I': [0] * 7, 'C': [0] * 7, 'D': [0, 0, 0, 0, 0, 2, 1]},
}


@dataclass(frozen=True)
class CampaignParams:
    """Section 8.5's parameters and our horizon."""

    obstacle_radius: float = 0.8
    obstacles: ConstraintTuning = ConstraintTuning(20.0, 1.0, 0.01, 0.0)
    """kappa_o, zeta_o of 8.5; the static margin delta_o (the paper gives none for Table 2)
    is that of the walls in Fig. 10 (``--delta-o``)."""
    agents: ConstraintTuning = ConstraintTuning(20.0, 1.0, 0.01, 0.0)
    walls: ConstraintTuning = ConstraintTuning(1.5, 1.0, 0.01, 0.0)
    s_a: float = 1.2
    kappa_s: float = 6.0
    horizon: float = 30.0
    """Simulated time [s]: the longest start-goal distance (about 20 m) at the hover
    reference speed of 2.9 m/s takes 7 s; 30 s leaves room for detours."""
    delay: float = 0.0
    """Radio delay [s] of the shared p^v (100 Hz delivery either way)."""
    retire: bool = True
    """Worlds whose agents have all arrived leave their batch early (same verdicts)."""
    attempts: int = 4000
    """Rejection-sampling draws per placed point before the placement restarts."""
    restarts: int = 5000
    """Placement restarts before "too dense". The spheres spacing needs more than 20 at
    (32, 32) and 236 for seed 9 of (34, 34) (a restart costs about 0.05 s there). A restart
    continues the same seeded stream, so a layout that placed within fewer restarts is
    unchanged."""
    spacing: str = 'margins'
    """Agent-agent spacing rule at the start and the goal, a key of :data:`SPACINGS`."""
    cbf_gain: float = FilterParams.cbf_gain
    """gamma [1/s] of the CBF-QP peers (cbf_si, cbf_di; ``--cbf-gain``)."""
    cbf_lag: float = FilterParams.cbf_lag
    """tau [s]: cbf_di's reaction time (``--cbf-lag``)."""
    plant: str = PAPER_PLANT
    vehicle: str = 'crazyflie.yaml'
    """The design's vehicle file, in config/ (``--vehicle``): the Crazyflie of section 8.1,
    or the design model of an identified one (``identified/cf2x_L250.yaml``)."""
    """The vehicles flown (``--plant``, :func:`~derg_ros.config.plant.parse_plant`): the
    paper's model, or an identified Crazyflie with the design unchanged."""


VERDICTS = 'I, C (pairs, obstacles, walls), C_wall, D at rest, D_moving; exact projection'
"""The verdicts and projection a campaign's rows were made with, stamped into its
``params.json``: rows of older code (D moving or not, walls not in C, the projection's
zero fallback) are not mixed in."""


def campaign_stamp(params: CampaignParams) -> dict:
    """The ``DIR/params.json`` fields that make two runs of the same seed comparable (a
    resume must match them): the horizon, delay, spacing and every open parameter."""
    return {'horizon': params.horizon, 'delay': params.delay,
            'instability': INSTABILITY_RULE, 'verdicts': VERDICTS, 'spacing': params.spacing,
            'delta_o': params.obstacles.delta, 'kappa_o': params.obstacles.kappa,
            'delta_a': params.agents.delta,
            # stamped only when not the default, so that stores made before it still resume
            **({'cbf_gain': params.cbf_gain}
               if params.cbf_gain != FilterParams.cbf_gain else {}),
            **({'cbf_lag': params.cbf_lag}
               if params.cbf_lag != FilterParams.cbf_lag else {}),
            **({'plant': params.plant} if params.plant != PAPER_PLANT else {}),
            **({'vehicle': params.vehicle} if params.vehicle != 'crazyflie.yaml' else {})}


def params_of_stamp(params: CampaignParams, stamp: dict) -> CampaignParams:
    """``params`` with the choices of a campaign's :func:`campaign_stamp` (to replay its
    runs; a stamp from before ``kappa_o`` and ``delta_a`` were stamped used the defaults)."""
    return replace(params, horizon=stamp['horizon'], delay=stamp['delay'],
                   spacing=stamp['spacing'],
                   obstacles=replace(params.obstacles, delta=stamp['delta_o'],
                                     kappa=stamp.get('kappa_o', params.obstacles.kappa)),
                   agents=replace(params.agents,
                                  delta=stamp.get('delta_a', params.agents.delta)),
                   cbf_gain=stamp.get('cbf_gain', FilterParams.cbf_gain),
                   cbf_lag=stamp.get('cbf_lag', FilterParams.cbf_lag),
                   plant=stamp.get('plant', PAPER_PLANT),
                   vehicle=stamp.get('vehicle', 'crazyflie.yaml'))
