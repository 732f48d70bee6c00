"""Table 2 Monte Carlo campaign: D-ERG against the Navigation-Field-only baseline (8.5).

``derg_campaign run --sims 500 --out DIR [--jobs N] [--horizon S] [--cells ...]``

A 16 m cube centred on the origin holds N_o spherical obstacles (R_o = 0.8 m) and N_a
spherical agents doing 3-D point-to-point transitions, placed at random (seeded) so that no
influence margin overlaps at the start or at the goal. Settings:

- 1a / 1b: the NF of section 7.2 with a constant Delta of 2.8 / 3.2;
- 2a / 2b: the D-ERG (Opt Inv, kappa_s = 6, hover Delta 2.9) with alpha_{o,a} = 0 / 0.05.

Counts per cell: I (runs with an instability), C (with a collision) and D (with a deadlock).
Finished simulations are appended to ``DIR/runs/*.jsonl`` as they complete, so a killed
campaign resumes where it stopped.

The package: :mod:`.paper` (the table and parameters), :mod:`.placement`, :mod:`.runner`
(governors, batches, verdict rows, the parallel loop), :mod:`.store` (JSONL), :mod:`.report`,
:mod:`.explain` and :mod:`.cli`; the fault campaign: :mod:`.fault_runs` and :mod:`.faults_cli`.

May import: the layers below it (core, radio, config, design, runtime, sim).
"""

from derg_ros.campaign.cli import main
from derg_ros.campaign.explain import explain_chunk, explain_run, format_explanation
from derg_ros.campaign.paper import (
    CELLS,
    PAPER_TABLE2,
    SETTING_LABELS,
    SETTINGS,
    CampaignParams,
    campaign_stamp,
    params_of_stamp,
)
from derg_ros.campaign.placement import HALF_SIDE, SPACINGS, PlacementError, place_cell
from derg_ros.campaign.report import format_table, report, tabulate
from derg_ros.campaign.runner import (
    cached_governor,
    closed_loop,
    prepare_chunk,
    run_campaign,
    run_chunk,
    run_verdicts,
    setting_governor,
    simulate_chunk,
)
from derg_ros.campaign.store import load_finished, runs_file

__all__ = ['CELLS', 'HALF_SIDE', 'PAPER_TABLE2', 'SETTINGS', 'SETTING_LABELS', 'SPACINGS',
           'CampaignParams', 'PlacementError', 'cached_governor', 'campaign_stamp',
           'closed_loop', 'explain_chunk', 'explain_run', 'format_explanation', 'format_table',
           'load_finished', 'main', 'params_of_stamp', 'place_cell', 'prepare_chunk', 'report',
           'run_campaign', 'run_chunk', 'run_verdicts', 'runs_file', 'setting_governor',
           'simulate_chunk', 'tabulate']

