"""ament_python package setup for derg_ros (colcon build / ros2 run derg_ros ...)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'derg_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'benchmarks']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + PACKAGE + '/config/scenarios', glob('config/scenarios/*.yaml')),
        ('share/' + PACKAGE + '/config/design', glob('config/design/*.yaml')),
        ('share/' + PACKAGE + '/config/crazyflies', glob('config/crazyflies/*.yaml')),
        ('share/' + PACKAGE + '/rosdep', ['rosdep/derg_ros.yaml']),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools', 'numpy', 'numba', 'scipy', 'pyyaml', 'matplotlib',
                      'mcap-ros2-support', 'tqdm', 'threadpoolctl'],
    extras_require={'test': ['pytest', 'hypothesis', 'rosbags', 'websockets', 'qpsolvers'],
                    'bench': ['qpsolvers', 'osqp', 'proxsuite', 'clarabel'],   # bench_peers
                    'orca': ['pyrvo'],     # the orca peer (pip install --no-deps pyrvo)
                    'campaign': ['dask', 'distributed'],      # derg_campaign, derg_faults
                    'dashboard': ['bokeh'],                    # their --dashboard
                    'design': ['cvxpy-base', 'clarabel', 'mpmath'],  # an unshipped design
                    'plants': ['drone-models==0.1.0'],  # --plant drone_models:... (sim)
                    'crazyflie': ['cflib==0.1.34'],     # crazyflie_bridge (real drones)
                    'scene': ['foxglove-sdk', 'protobuf'],    # scene.mcap, derg_run --live
                    'netem': ['NetfilterQueue']},   # multihost.sh --netem-user (no sch_netem)
    zip_safe=True,
    maintainer='derg_ros developers',
    maintainer_email='derg-ros@example.com',
    description='Distributed Explicit Reference Governor for nano-quadrotor swarms.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'derg_sim = derg_ros.tools.derg_sim:main',
            'derg_design = derg_ros.tools.derg_design:main',
            'derg_campaign = derg_ros.campaign.cli:main',
            'derg_faults = derg_ros.campaign.faults_cli:main',
            'derg_fuzz = derg_ros.tools.fuzz:main',
            'derg_agent = derg_ros.nodes.derg_agent:main',
            'derg_swarm = derg_ros.nodes.derg_swarm:main',
            'sim_world = derg_ros.nodes.sim_world:main',
            'radio_bridge = derg_ros.nodes.radio_bridge:main',
            'derg_recorder = derg_ros.nodes.recorder:main',
            'derg_goal = derg_ros.nodes.derg_goal:main',
            'wand_teleop = derg_ros.nodes.wand_teleop:main',
            'derg_run = derg_ros.nodes.derg_run:main',
            'derg_warm = derg_ros.nodes.warm:main',
            'crazyflie_bridge = derg_ros.nodes.crazyflie_bridge:main',
            'derg_virtual_cf = derg_ros.crazyflie.virtual:main',
        ],
    },
)
