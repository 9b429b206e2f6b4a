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
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "3")
    monkeypatch.delenv("PYDANTIC_DISABLE_PLUGINS", raising=False)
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
        from psdbake.app.option_defaults import frozen_imports
        assert gc.isenabled() and gc.get_freeze_count() == 0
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
