"""Suite-wide settings."""

import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    """Fixed threads (the spec's determinism condition) and no oversubscription on 2 cores:
    the suite's networks are tiny, where one thread is also the fastest."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
