"""The oracle of test_identified_plant.py, run in a process of its own: drone-models'
first-principles dynamics, called directly, on the inputs read from stdin (JSON), with its
answers on stdout (JSON). The library must be imported before scipy, with
SCIPY_ARRAY_API=1, which the test's own process cannot do."""

import json
import os
import sys
import warnings

os.environ['SCIPY_ARRAY_API'] = '1'
import drone_models  # noqa: E402, F401 - first, as the library asks
import numpy as np  # noqa: E402
from drone_models.core import load_params, parametrize  # noqa: E402
from drone_models.first_principles import dynamics  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402


def main() -> None:
    """Answer each case: the parameters, then the derivatives with and without rotor lag."""
    request = json.load(sys.stdin)
    configuration = request['configuration']
    params = load_params('first_principles', configuration)
    fn = parametrize(dynamics, configuration)
    x = np.asarray(request['x'])
    rotor, command = np.asarray(request['rotor']), np.asarray(request['command'])
    force = np.asarray(request['force'])
    quat = Rotation.from_euler('ZYX', x[:, [5, 4, 3]]).as_quat()
    lagged = fn(pos=x[:, :3], quat=quat, vel=x[:, 6:9], ang_vel=x[:, 9:12], cmd=command,
                rotor_vel=rotor, dist_f=force)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')      # "rotor velocity not provided": meant here
        direct = fn(pos=x[:, :3], quat=quat, vel=x[:, 6:9], ang_vel=x[:, 9:12],
                    cmd=command, rotor_vel=None, dist_f=force)
    json.dump({
        'params': {k: np.asarray(v).tolist() for k, v in params.items()},
        'lagged': {'pos_dot': lagged[0].tolist(), 'vel_dot': lagged[2].tolist(),
                   'ang_vel_dot': lagged[3].tolist(), 'rotor_dot': lagged[4].tolist()},
        'direct': {'pos_dot': direct[0].tolist(), 'vel_dot': direct[2].tolist(),
                   'ang_vel_dot': direct[3].tolist()},
    }, sys.stdout)


if __name__ == '__main__':
    main()
