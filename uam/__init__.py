"""uam: learning and evaluating speed-advisory controllers at an urban-air-mobility merging point.

After ``import uam``, ``gymnasium.make("uam/Merge-v0")`` builds the paper's
centralized environment (:class:`uam.CentralizedMergeEnv`, the centralizer wrapper),
``gymnasium.make("uam/MergeStream-v0")`` the same controller in continuous operations
(:mod:`uam.stream_env`);
:class:`uam.MergeParallelEnv` is the PettingZoo view with one agent per aircraft.
"""

from uam.centralized import CentralizedMergeEnv, decode_action
from uam.core import BatchSim, MergeSim, StepEvents, global_observation, team_reward
from uam.parallel import MergeParallelEnv, MergeStreamParallelEnv
from uam.params import LocalRewardParams, RewardParams, SectorParams, StreamParams, TrafficParams, VehicleType
from uam.scenario import (
    EXIT,
    Scenario,
    sample_scenario,
    sample_scenarios,
    scenario_preset,
    traffic_preset,
)
from uam.stream import StreamSim, sample_stream, sample_streams
from uam.vehicles import VEHICLE_PRESETS, vehicle_preset, with_vehicles

__version__ = "0.1.0"

__all__ = [
    "VehicleType",
    "VEHICLE_PRESETS",
    "vehicle_preset",
    "with_vehicles",
    "BatchSim",
    "CentralizedMergeEnv",
    "EXIT",
    "LocalRewardParams",
    "MergeParallelEnv",
    "MergeSim",
    "MergeStreamParallelEnv",
    "RewardParams",
    "Scenario",
    "SectorParams",
    "StepEvents",
    "StreamParams",
    "StreamSim",
    "TrafficParams",
    "decode_action",
    "global_observation",
    "sample_scenario",
    "sample_scenarios",
    "sample_stream",
    "sample_streams",
    "scenario_preset",
    "team_reward",
    "traffic_preset",
]


def __getattr__(name: str):
    # the deprecated alias (uam.centralized's PEP 562 hook warns)
    if name == "CentralizedController":
        from uam import centralized

        return centralized.__getattr__(name)
    raise AttributeError(f"module 'uam' has no attribute {name!r}")


def _register() -> None:
    import gymnasium

    if "uam/Merge-v0" not in gymnasium.registry:
        gymnasium.register(
            id="uam/Merge-v0",
            entry_point="uam.centralized:CentralizedMergeEnv",
            vector_entry_point="uam.vector:MergeVectorEnv",
        )
    if "uam/MergeStream-v0" not in gymnasium.registry:
        gymnasium.register(
            id="uam/MergeStream-v0",
            entry_point="uam.stream_env:MergeStreamEnv",
            vector_entry_point="uam.stream_env:MergeStreamVectorEnv",
        )


_register()
