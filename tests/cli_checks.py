"""Shared by the CLI boundary tests (tests/test_reliability.py, tests/test_input_checks.py):
a tiny tune config and the one-line-error check."""

import json

#: A tune config that runs in seconds.
TINY = {"train_runs": 2, "val_runs": 1, "test_runs": 1, "duration": 0.2, "batch": 1, "steps": 6,
        "validate_every": 1, "checkpoint_every": 1, "patience": 100}


def one_line_error(capsys, code, expected=2):
    """The captured stderr of a CLI call that exited ``expected``: one line, no traceback."""
    err = capsys.readouterr().err.strip()
    assert code == expected, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def tiny_config(tmp_path, **fields):
    """A new config file in ``tmp_path``: `TINY` with ``fields``."""
    path = tmp_path / f"cfg{len(list(tmp_path.glob('cfg*.json')))}.json"
    path.write_text(json.dumps({**TINY, **fields}))
    return str(path)
