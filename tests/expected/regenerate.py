"""Regenerate tests/expected/real_logs.json: what ``arenaloc run LOG --init gt --json`` reports on the
shared real logs with the shipped profile.

    python tests/expected/regenerate.py [--data DIR]

Runs the command line in a subprocess on every log of the data folder (default ``$ARENALOC_DATA``,
else ``../shared/data`` beside the repository, as the tests find it) and on the measured task logs
in its ``measured/`` folder, and stores per log the figures ``tests/test_estimator.py`` holds the
filter to. Run it after a change that is meant to move the figures (a model, a gate, a default of
the profile), read the diff of the file in review, and commit it with the change. A change that is
not meant to move them should leave the file as it is: if it does not, the test says which log and
figure moved.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
OUT = HERE / "real_logs.json"
#: What the command is run with; the test runs the task logs without ``--init gt`` (it is the default).
COMMAND = ("run", "--init", "gt", "--json", "--no-write")
#: The figures kept per log (keys of ``arenaloc run --json``).
FIGURES = ("samples", "position_rmse_m", "max_position_error_m", "final_position_error_m", "yaw_rmse_deg")


def logs(data: Path) -> list[Path]:
    """The logs the file covers: every regenerated log, and the measured task logs."""
    return sorted(data.glob("*.mat")) + sorted((data / "measured").glob("task*.mat"))


def key(path: Path, data: Path) -> str:
    """A log's name in the file: its path below the data folder, without ``.mat`` (``measured/task1_1``)."""
    return path.relative_to(data).with_suffix("").as_posix()


def run(paths: list[Path]) -> list[dict]:
    """``arenaloc run`` on logs of one folder (one process: outputs are named by the log's file name)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (str(ROOT / "src"), os.environ.get("PYTHONPATH"))))}
    done = subprocess.run([sys.executable, "-m", "arenaloc", *COMMAND, *map(str, paths)], capture_output=True,
                          text=True, env=env, check=False)
    if done.returncode != 0:
        sys.exit(f"arenaloc run failed ({done.returncode}):\n{done.stderr}")
    return json.loads(done.stdout)


def main() -> None:
    default = Path(os.environ.get("ARENALOC_DATA", ROOT.parent / "shared" / "data"))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=default, help=f"the shared logs (default {default})")
    args = parser.parse_args()
    data = args.data.resolve()
    paths = logs(data)
    if not paths:
        sys.exit(f"no logs in {data}")
    figures = {}
    for folder in sorted({p.parent for p in paths}):
        group = [p for p in paths if p.parent == folder]
        for path, result in zip(group, run(group), strict=True):
            assert result["log"] == path.stem, (result["log"], path)
            figures[key(path, data)] = {name: result[name] for name in FIGURES}
    stored = {
        "about": "arenaloc run LOG " + " ".join(COMMAND[1:]) + " on the shared real logs, shipped profile; "
                 "regenerate with tests/expected/regenerate.py (docs/development.md)",
        "profile": "default",
        "logs": figures,
    }
    OUT.write_text(json.dumps(stored, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {OUT.relative_to(ROOT)}: {len(figures)} logs")


if __name__ == "__main__":
    main()
