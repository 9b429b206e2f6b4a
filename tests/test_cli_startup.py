"""The command line's process settings (psdbake.app.option_defaults, bench/README.md
"Start-up"): the environment defaults keep what the user set, and a bake's first import of
its modules runs with the cyclic collector paused and freezes what it made, once."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap

from psdbake.app.option_defaults import frozen_imports, process_defaults


def test_process_defaults_keep_what_the_user_set(monkeypatch) -> None:
    monkeypatch.setattr("psdbake.app.option_defaults._COMMAND_LINE", False)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    # set, then removed: monkeypatch records the session's own value (unset) and restores it
    # (a delenv of an unset name records nothing, and process_defaults' value leaked on)
    monkeypatch.setenv("PYDANTIC_DISABLE_PLUGINS", "recorded")
    monkeypatch.delenv("PYDANTIC_DISABLE_PLUGINS")
    process_defaults()
    assert os.environ["OPENBLAS_NUM_THREADS"] == "3"
    assert os.environ["PYDANTIC_DISABLE_PLUGINS"] == "__all__"
    monkeypatch.setenv("PYDANTIC_DISABLE_PLUGINS", "")  # the user's: plugins on
    process_defaults()
    assert os.environ["PYDANTIC_DISABLE_PLUGINS"] == ""


def test_frozen_imports_pauses_collection_and_freezes_once() -> None:
    # in a child: freezing is process-wide, and this test process must keep collecting
    code = textwrap.dedent(
        """
        import gc, sys
        from psdbake.app.option_defaults import frozen_imports, process_defaults
        assert gc.isenabled() and gc.get_freeze_count() == 0
        with frozen_imports("json"):  # not the command line's process: nothing frozen
            import json
        assert gc.isenabled() and gc.get_freeze_count() == 0
        del sys.modules["json"]
        process_defaults()
        with frozen_imports("json"):
            assert not gc.isenabled()
            import json
        frozen = gc.get_freeze_count()
        assert gc.isenabled() and frozen > 0, frozen
        with frozen_imports("json"):  # loaded: nothing done
            assert gc.isenabled()
        assert gc.get_freeze_count() == frozen
        gc.disable()
        with frozen_imports("csv"):  # a paused collector stays paused
            import csv
        assert not gc.isenabled()
        print("ok")
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_frozen_imports_does_nothing_for_a_loaded_module() -> None:
    frozen = gc.get_freeze_count()
    with frozen_imports("os"):
        assert gc.isenabled()
    assert gc.get_freeze_count() == frozen


def test_the_typer_app_run_in_process_freezes_none_of_the_callers_garbage(tmp_path) -> None:
    """CliRunner (or any tool embedding the app) is not the command line's process: its
    bake imports the pipeline and freezes nothing (gc.freeze would keep the caller's
    pending cyclic garbage alive for good)."""
    code = textwrap.dedent(
        f"""
        import gc
        from typer.testing import CliRunner
        from psdbake.app.cli import app
        out = {str(tmp_path / "out.glb")!r}
        done = CliRunner().invoke(app, ["bake", "nope.glb", "nope.yaml", "-o", out, "-q"])
        import sys
        assert "psdbake.bake.pipeline" in sys.modules
        assert done.exit_code == 2, (done.exit_code, done.output)
        assert gc.get_freeze_count() == 0, gc.get_freeze_count()
        print("ok")
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"
