import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small convolutions on a shared, loaded 2-core machine run far faster on one intra-op
    thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
