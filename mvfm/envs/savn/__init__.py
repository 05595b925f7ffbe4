"""SAVN's offline AI2-THOR data format: the state graph, the reader/writer and the ``savn-offline`` env.

Nothing heavy is imported here; ``mvfm.envs.savn.env`` and ``mvfm.envs.savn.format`` import h5py lazily.
"""
