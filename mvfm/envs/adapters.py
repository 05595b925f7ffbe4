"""Registration of the adapter envs: SAVN's offline data, live AI2-THOR, and any gymnasium env.

Registration is lazy (``"module:attr"`` strings): importing ``mvfm.envs`` imports none of h5py, ai2thor,
highway_env or pygame.
"""

from __future__ import annotations

from mvfm.envs.registry import register_env

_registered = False


def register_adapters() -> None:
    """Register ``savn-offline``, ``thor``, ``gym`` (``gym:<id>``) and ``highway`` (once; later calls do nothing)."""
    global _registered
    if _registered:
        return
    _registered = True
    register_env(
        "savn-offline",
        "mvfm.envs.savn.env:SavnOfflineEnv",
        description="SAVN's offline AI2-THOR data (graph.json + images.hdf5 per FloorPlan), or ProcRoom exported to it",
        gym_id="mvfm/SavnOffline-v0",
    )
    register_env(
        "thor",
        "mvfm.envs.thor.env:ThorEnv",
        description="Live AI2-THOR through the optional ai2thor package (pip install mvfm[thor])",
        gym_id="mvfm/Thor-v0",
    )
    register_env(
        "gym",
        "mvfm.envs.gym_wrapper:GymNavigationEnv",
        description="Any gymnasium env with rgb_array rendering and Discrete actions: gym:<env id>",
        takes_argument=True,
        argument_name="env_id",
    )
    register_env(
        "highway",
        "mvfm.envs.gym_wrapper:make_highway",
        description="highway-env's highway-fast-v0 through the gym wrapper (pip install mvfm[highway])",
        gym_id="mvfm/Highway-v0",
    )
