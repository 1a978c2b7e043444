import pytest

from stochact.link.auth import generate_key, write_key


@pytest.fixture
def key():
    """A fresh pairing key, shared by the simulated car and its driver."""
    return generate_key()


@pytest.fixture
def key_file(key, tmp_path):
    """`key` in a key file, as `stochact car-pair` writes it."""
    return write_key(tmp_path / "car.key", key)
