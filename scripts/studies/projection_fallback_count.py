"""How often the old projection's zero fallback fired (issue 15). Run in a worktree of
643bce0 (its module paths are that commit's) with projection_fallback_643bce0.patch applied:

    git worktree add /tmp/wt_old 643bce0 && cd /tmp/wt_old && git apply PATCH
    PYTHONPATH=/tmp/wt_old python projection_fallback_count.py SEEDS_FILE OUT.json
"""
import json
import sys

import numpy as np

from derg_ros import simulator
from derg_ros.campaign.paper import CampaignParams
from derg_ros.campaign.runner import closed_loop, prepare_chunk, run_verdicts

params = CampaignParams()
deadlocked = [int(s) for s in open(sys.argv[1]).read().split(',')]
jobs = [('2a', (34, 34), deadlocked, 'the 104 deadlocked'),
        ('2a', (34, 34), list(range(50)), 'seeds 0-49'),
        ('2b', (34, 34), list(range(50)), 'seeds 0-49'),
        ('2a', (28, 28), list(range(50)), 'seeds 0-49'),
        ('2a', (13, 13), list(range(50)), 'seeds 0-49')]
out = []
for setting, cell, seeds, label in jobs:
    counts, rows = [], []
    for i in range(0, len(seeds), 13):
        part = seeds[i:i + 13]
        chunk = prepare_chunk(setting, cell, part, params)
        simulator.FALLBACKS[:] = 0
        stats, _ = closed_loop(chunk, params.horizon, params.delay, retire=True)
        counts += simulator.FALLBACKS[:len(part)].tolist()
        rows += run_verdicts(stats, part, chunk['gov'].vehicle.radius)
    counts = np.array(counts)
    stuck = np.array([r['D'] for r in rows])
    entry = {'setting': setting, 'cell': cell, 'runs': label, 'n': len(seeds),
             'runs_with_fallback': int((counts > 0).sum()),
             'fallback_agent_steps': int(counts.sum()), 'max_in_one_run': int(counts.max()),
             'deadlocked_old_verdict': int(stuck.sum()),
             'deadlocked_with_fallback': int(((counts > 0) & stuck).sum())}
    print(json.dumps(entry), flush=True)
    out.append(entry)
json.dump(out, open(sys.argv[2], 'w'), indent=1)
