"""The commands' entry: their modules imported with the cyclic collector paused, then frozen."""
from __future__ import annotations

import gc

import pytest

from motionbase.cli import command


def test_a_command_imports_with_the_collector_paused_and_runs_with_it_on(tmp_path, monkeypatch):
    (tmp_path / "mb_probe_command.py").write_text(
        "import gc\nPAUSED = not gc.isenabled()\n\ndef main():\n    return 0 if PAUSED and gc.isenabled() else 3\n")
    (tmp_path / "mb_broken_command.py").write_text("raise ImportError('a broken command')\n")
    (tmp_path / "mb_probe_off_command.py").write_text("import gc\n\ndef main():\n    return 3 if gc.isenabled() else 4\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert command("mb_probe_command") == 0
        assert gc.isenabled() and gc.get_freeze_count() > 0  # what was imported is frozen
        gc.unfreeze()
        with pytest.raises(ImportError, match="a broken command"):
            command("mb_broken_command")
        assert gc.isenabled()  # on again after a failed import
        gc.unfreeze()
        gc.disable()  # a process that had it off keeps it off
        assert command("mb_probe_off_command") == 4 and not gc.isenabled()
    finally:
        gc.unfreeze()
        gc.enable()
