"""The pairing key file: made by `stochact car-pair`, private to its owner, and clear about damage."""

import stat

import pytest
import typer
from typer.testing import CliRunner

from stochact.link import LinkError
from stochact.link.auth import generate_key, load_key, write_key
from stochact.link.cli import register
from stochact.link.firmware import main as fw


def test_key_file_round_trips_and_is_private(tmp_path):
    key = generate_key()
    path = write_key(tmp_path / "nested" / "car.key", key)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert load_key(path).secret == key.secret
    assert fw.load_key(str(path)) == key.secret  # the board reads the very same file


def test_overwriting_a_key_needs_force(tmp_path):
    path = tmp_path / "car.key"
    path.write_text("old")
    path.chmod(0o644)
    with pytest.raises(LinkError, match="unpairs every car"):
        write_key(path, generate_key())
    key = generate_key()
    write_key(path, key, overwrite=True)
    assert load_key(path).secret == key.secret and stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize("content, message", [
    (None, "no car key at"),
    ("ab" * 16 + "\n", "holds 16 bytes, a car key is 32"),
    ("zz" * 32 + "\n", "is not a line of hex digits"),
    (b"\xff\xfe" * 32, "is not a line of hex digits"),
])
def test_a_bad_key_file_is_one_clear_line(tmp_path, content, message):
    path = tmp_path / "car.key"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is not None:
        path.write_text(content)
    with pytest.raises(LinkError, match=message) as err:
        load_key(path)
    text = str(err.value)
    assert str(path) in text and "stochact car-pair" in text and "\n" not in text
    if isinstance(content, str):
        assert content.strip() not in text  # a key, even a damaged one, is never echoed


def test_firmware_treats_a_missing_or_damaged_key_file(tmp_path):
    assert fw.load_key(str(tmp_path / "absent.key")) is None
    (tmp_path / "short.key").write_text("ab" * 16)
    with pytest.raises(ValueError, match="32 bytes"):
        fw.load_key(str(tmp_path / "short.key"))


@pytest.fixture
def cli():
    app = typer.Typer()
    register(app)
    return app


def test_cli_car_pair_writes_a_key_and_says_how_to_install_it(cli, tmp_path):
    path = tmp_path / "car.key"
    result = CliRunner().invoke(cli, ["car-pair", "--key", str(path)])
    assert result.exit_code == 0, result.output
    assert f"mpremote cp {path} :car.key" in result.output
    assert load_key(path).secret.hex() not in result.output
    again = CliRunner().invoke(cli, ["car-pair", "--key", str(path)])
    assert again.exit_code == 1 and "--force" in again.output and len(again.output.strip().splitlines()) == 1
    assert CliRunner().invoke(cli, ["car-pair", "--key", str(path), "--force"]).exit_code == 0
