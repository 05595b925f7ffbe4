"""Live AI2-THOR through the optional ``ai2thor`` package (``pip install mvfm[thor]``).

``ai2thor`` is imported only when a ``ThorEnv`` is built; importing this package never needs it.
"""
