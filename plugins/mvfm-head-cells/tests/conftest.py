"""The cells head under test: registered from this checkout when the distribution is not installed."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session", autouse=True)
def cells_registered():
    """``cells`` in the head registry: through its entry point once ``pip install -e plugins/mvfm-head-cells`` has run,
    else registered here under the same name and distribution (the module must then be on ``sys.path``)."""
    from mvfm.perception.head import HEADS

    if "cells" not in HEADS.names():
        HEADS.register("cells", "mvfm_head_cells.model:CellsHead", distribution="mvfm-head-cells", version="0.1.0")
    return "cells"
