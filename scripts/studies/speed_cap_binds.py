"""How often the 3 m/s reference speed cap binds for the D-ERG (issue 15): 8 worlds a cell,
every step recorded. Run on commit 7abdc5a (its module paths are that commit's):
python speed_cap_binds.py OUT.json"""
import json
import sys

import numpy as np

from derg_ros.campaign.paper import CampaignParams
from derg_ros.campaign.runner import closed_loop, prepare_chunk

params = CampaignParams()
out = []
for setting in ('2a', '2b'):
    for cell in ((13, 13), (28, 28), (34, 34)):
        chunk = prepare_chunk(setting, cell, list(range(8)), params)
        cap = chunk['gov'].erg.reference_speed_max
        _, rec = closed_loop(chunk, params.horizon, params.delay, record=True)
        v = rec['v'][..., :3]
        speed = np.linalg.norm(np.diff(v, axis=0), axis=-1) / chunk['gov'].erg.dt
        capped = speed >= cap * (1 - 1e-9)
        entry = {'setting': setting, 'cell': cell, 'worlds': 8,
                 'agent_steps': int(speed.size), 'capped_agent_steps': int(capped.sum()),
                 'capped_share': float(capped.mean()), 'max_pv_speed': float(speed.max()),
                 'p99_pv_speed': float(np.percentile(speed, 99))}
        print(json.dumps(entry), flush=True)
        out.append(entry)
        del rec, v, speed, capped
json.dump(out, open(sys.argv[1], 'w'), indent=1)
