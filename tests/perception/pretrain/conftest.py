import pytest
import torch

from tests.perception.pretrain.fakes import register_tiny_head


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)
    register_tiny_head()
    yield
