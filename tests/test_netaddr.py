"""--allow-remote names what it binds (#25): 0.0.0.0 is every interface, and it says so."""

import socket

import pytest

from hsastudy.errors import HsaStudyError
from hsastudy.netaddr import interfaces_bound, listen_ip
from tests.helpers import free_port, run_cli


def test_an_unspecified_address_is_named_as_every_interface_by_name():
    names = [name for _, name in socket.if_nameindex()]
    for ip in ("0.0.0.0", "::"):
        said = interfaces_bound(ip)
        assert "every network interface" in said
        assert all(name in said for name in names)
    assert interfaces_bound("127.0.0.1") == "127.0.0.1"


def test_a_non_loopback_address_needs_allow_remote():
    with pytest.raises(HsaStudyError, match="not a loopback"):
        listen_ip("0.0.0.0", "--device", "listening", allow_remote=False)
    assert listen_ip("0.0.0.0", "--device", "listening", allow_remote=True) == "0.0.0.0"


def test_device_check_on_every_interface_says_so(tmp_path):
    port = free_port()
    r = run_cli("device", "check", f"udp://0.0.0.0:{port}", "--seconds", "0.2", "--allow-remote")
    said = r.stdout + r.stderr
    assert "every network interface" in said and "(lo" in said
