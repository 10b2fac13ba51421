"""SerialComm and get_comm() without MPI."""

import numpy as np

from pardem.comm import SerialComm, get_comm


def test_serial_comm_interface():
    c = SerialComm()
    assert (c.rank, c.size, c.mpi_comm) == (0, 1, None)
    assert c.allreduce_sum(3) == 3 and c.allreduce_max(2.5) == 2.5 and c.allreduce_min(-1) == -1
    a = np.arange(4.0)
    out = c.allreduce_sum(a)
    assert out is not a and np.array_equal(out, a)
    assert c.bcast({"k": 1}) == {"k": 1}
    assert c.exscan_sum(7) == 0
    c.barrier()
    assert c.split(3) is c
    c.free()


def test_pardem_serial_env_forces_serial(monkeypatch):
    monkeypatch.setenv("PARDEM_SERIAL", "1")
    assert isinstance(get_comm(), SerialComm)


def test_serial_without_mpi4py(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name.startswith("mpi4py"):
            raise ImportError("no mpi4py (test)")
        return real_import(name, *args, **kwargs)

    monkeypatch.delenv("PARDEM_SERIAL", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    assert isinstance(get_comm(), SerialComm)


def test_cli_info_serial(monkeypatch, capsys):
    from pardem.cli import COMMANDS, main

    assert "info" in COMMANDS
    monkeypatch.setenv("PARDEM_SERIAL", "1")
    assert main(["info"]) == 0
    out = capsys.readouterr().out
    assert "SerialComm" in out and "numpy" in out
    assert main([]) == 2
