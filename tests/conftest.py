"""Suite-wide settings."""

import shutil
from pathlib import Path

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


@pytest.fixture(autouse=True, scope="session")
def leave_no_ray_token():
    """A local Ray instance (the Ray executor's tests) writes ``~/.ray/auth_token`` where none exists: what the
    suite made there it removes again, so that nothing of one run is left for the next (a user's own token, there
    before the suite, is left alone)."""
    folder = Path.home() / ".ray"
    existed = folder.exists()
    token_existed = (folder / "auth_token").exists()
    yield
    if not token_existed:
        (folder / "auth_token").unlink(missing_ok=True)
    if not existed and folder.is_dir() and not any(folder.iterdir()):
        shutil.rmtree(folder, ignore_errors=True)
