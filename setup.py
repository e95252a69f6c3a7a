"""ament_python package `flexlink`.

`colcon build` installs the node executables into ``install/flexlink/lib/flexlink/`` (see
setup.cfg), which is where ``ros2 run flexlink <node>`` looks. ``pip install -e .`` into the
project's ``.venv`` installs the same entry points into ``.venv/bin``.
"""
import glob

from setuptools import find_packages, setup

PACKAGE = "flexlink"

NODES = {
    "sim_node": "flexlink_ros.sim_node:main",
    "estimator_node": "flexlink_ros.estimator_node:main",
    "mpc_node": "flexlink_ros.mpc_node:main",
    "lq_node": "flexlink_ros.lq_node:main",
    "scenario_node": "flexlink_bringup.scenario_node:main",
    "recorder_node": "flexlink_bringup.recorder_node:main",
    "hw_bridge_node": "flexlink_ros.hw_bridge_node:main",
    "udp_emulator": "flexlink_hw.udp_emulator:main",
    "description_node": "flexlink_bringup.description_node:main",
    "visualizer_node": "flexlink_bringup.visualizer_node:main",
    "excitation_node": "flexlink_bringup.excitation_node:main",
}

COMMANDS = {
    "flexlink-modes": "flexlink_model.modes_cli:main",
    "flexlink-simulate": "flexlink_sim.simulate_cli:main",
    "flexlink-experiment": "flexlink_sim.experiment_cli:main",
    "flexlink-identify": "flexlink_sim.identify_cli:main",
    "flexlink-identify-runs": "flexlink_sim.identify_cli:main_runs",
    "flexlink-tune": "flexlink_sim.tune_cli:main",
    "flexlink-bringup": "flexlink_bringup.bringup:main",
    "flexlink-report": "flexlink_bringup.report_cli:main",
    "flexlink-device-check": "flexlink_hw.device_check:main",
    "flexlink-node-reference": "flexlink_bringup.node_reference:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench", "bench.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob.glob("config/*.yaml"))),
    ],
    install_requires=["setuptools"],
    # The NI boards need NI-DAQmx (the driver from NI) and its Python API; optional.
    # "test": colcon test runs pytest when the package declares it as a test dependency.
    extras_require={"nidaqmx": ["nidaqmx==1.7.0"], "test": ["pytest"]},
    zip_safe=False,
    maintainer="flexlink developers",
    maintainer_email="flexlink@example.org",
    description="Flexible-link manipulator model, simulator, estimators, MPC/LQ control and hardware bridge.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [f"{name} = {target}" for name, target in {**NODES, **COMMANDS}.items()],
    },
)
