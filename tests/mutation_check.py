"""Mutation check: break one safety mechanism at a time in a scratch copy and show a test turns red.

Usage: ``python tests/mutation_check.py [NAME ...]`` (all mutations without names; ``--list``
lists them). For each mutation the repository's tracked files (as they are in the working tree)
are copied to a temporary folder, one exact piece of product code is replaced (it must occur
exactly once), and the tests named for it run there (``python -m pytest -q``, with the copy
first on ``PYTHONPATH`` so that every process, the simulator and supervisor subprocesses too,
imports the mutated code). A mutation is *caught* when those tests fail. The script prints one
line per mutation with the tests that failed and exits 1 if any mutant survived (or a
replacement no longer matches the code), 0 otherwise. Not collected by pytest (no ``test_``
prefix): it runs the test suite's parts itself, several minutes in all.
"""
from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Mutation:
    """Replace ``old`` (exactly once) by ``new`` in ``path``; ``tests`` are expected to catch it."""

    name: str
    what: str
    path: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTATIONS = (
    Mutation("guard-box", "the setpoint guard lets non-finite and out-of-box setpoints through",
             "gcs/supervisor/guard.py",
             "return ~(np.abs(setpoints).max(axis=1, initial=0.0) <= self.sigma + BOX_TOLERANCE)",
             "return np.zeros(setpoints.shape[0], dtype=bool)",
             ("tests/test_setpoint_guard.py",)),
    Mutation("guard-rows", "the setpoint guard checks no row a status promises",
             "gcs/supervisor/guard.py",
             "        controlled, status = snap.controlled, command.status\n",
             "        return np.zeros(setpoints.shape[0], dtype=bool)\n",
             ("tests/test_setpoint_guard.py",)),
    Mutation("link-refusal", "the links send any setpoint they are given",
             "gcs/links/base.py",
             "    if velocity.shape == (3,) and np.abs(velocity).max() <= sigma_mps + SETPOINT_BOX_TOLERANCE_MPS \\\n"
             "            and np.isfinite(yaw_enu_rad):",
             "    if True:",
             ("tests/test_setpoint_guard.py", "tests/test_mavsdk_link.py")),
    Mutation("hold", "a stop commands no airborne UAV to hold",
             "gcs/supervisor/loop.py",
             "            if mission.phase in AIRBORNE_PHASES:\n"
             "                self.uavs.send_command(uav_id, CMD_DO_SET_MODE, HOLD_MODE_PARAMS, self._now)\n"
             "                held.append(uav_id)",
             "            if False:\n                pass",
             ("tests/test_supervisor.py", "tests/test_stop_and_hold.py")),
    Mutation("touchdown-off-pad", "touchdown is declared low and slow anywhere, not only over the pad",
             "gcs/supervisor/mission.py",
             "low = over_pad and height < self.cfg.landed_height_m",
             "low = height < self.cfg.landed_height_m",
             ("tests/test_supervisor.py", "tests/test_simulate.py", "tests/test_world.py")),
    Mutation("on-ground-off-pad", "a vehicle reporting ON_GROUND has touched down, over its pad or not",
             "gcs/supervisor/mission.py",
             "on_ground = over_pad and state.landed_state == LANDED_STATE_ON_GROUND",
             "on_ground = state.landed_state == LANDED_STATE_ON_GROUND",
             ("tests/test_supervisor.py", "tests/test_simulate.py", "tests/test_world.py")),
    Mutation("touchdown-always", "touchdown is declared after landed_hold_s in LANDING, at any height",
             "gcs/supervisor/mission.py",
             "low = over_pad and height < self.cfg.landed_height_m and speed < self.cfg.landed_speed_mps",
             "low = True",
             ("tests/test_supervisor.py", "tests/test_simulate.py", "tests/test_world.py")),
    Mutation("stale-ugv-hold", "a UAV keeps descending onto a pad whose UGV state is stale or gone",
             "gcs/supervisor/loop.py",
             "        target_position = np.where(pad_fresh[:, None], pad_position, pad_position + self._hold_offset)\n",
             "        pad_fresh = np.ones_like(pad_fresh)\n"
             "        target_position = np.where(pad_fresh[:, None], pad_position, pad_position + self._hold_offset)\n",
             ("tests/test_supervisor.py",)),
    Mutation("pair-row-order2", "the order-2 collision row forgets the squared closing speed in h_s''",
             "gcs/control/rows.py",
             "    rest = 2.0 * row_dot(dv, dv) + gains.k1 * gains.k2 * h",
             "    rest = gains.k1 * gains.k2 * h",
             ("tests/test_barriers.py", "tests/test_supervisor.py")),
    Mutation("pair-row-order1", "the order-1 collision row lets h_s fall ten times faster",
             "gcs/control/rows.py",
             "        lb = -gains.rho_s * h\n",
             "        lb = -10.0 * gains.rho_s * h\n",
             ("tests/test_barriers.py", "tests/test_filter.py")),
    Mutation("lag-range", "the order-2 rows ignore tau_fast_ratio (the lag range)",
             "gcs/control/rows.py",
             "    if tau_fast_ratio == 1.0:\n        return known - rest\n",
             "    if True:\n        return known - rest\n",
             ("tests/test_barriers.py", "tests/test_filter.py")),
)


def scratch_copy(into: Path) -> None:
    """The repository's tracked files, as they are in the working tree, copied ``into``."""
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=REPOSITORY, capture_output=True, check=True).stdout
    for name in filter(None, listed.decode().split("\0")):
        source = REPOSITORY / name
        if source.is_file():
            target = into / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)


def apply(mutation: Mutation, root: Path) -> None:
    """Replace the mutation's code in the copy at ``root``; ValueError unless it occurs exactly once."""
    path = root / mutation.path
    text = path.read_text()
    if text.count(mutation.old) != 1:
        raise ValueError(f"{mutation.path}: the code to mutate occurs {text.count(mutation.old)} times, not once")
    path.write_text(text.replace(mutation.old, mutation.new))


def failed_tests(root: Path, tests: tuple[str, ...]) -> tuple[int, list[str]]:
    """Run ``tests`` in the copy at ``root``: pytest's exit status and the ids of the failed tests."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf", *tests],
                          cwd=root, env=env, capture_output=True, text=True)
    return done.returncode, re.findall(r"^(?:FAILED|ERROR) (\S+)", done.stdout, flags=re.MULTILINE)


def check(mutation: Mutation) -> bool:
    """Apply ``mutation`` in a fresh scratch copy and run its tests; prints the outcome, True when caught."""
    with tempfile.TemporaryDirectory(prefix=f"mutation-{mutation.name}-") as folder:
        root = Path(folder)
        scratch_copy(root)
        try:
            apply(mutation, root)
        except ValueError as error:
            print(f"{mutation.name}: NOT APPLIED ({error})", flush=True)
            return False
        status, failed = failed_tests(root, mutation.tests)
    caught = status == 1 and bool(failed)
    verdict = "caught by " + ", ".join(failed) if caught else f"SURVIVED (pytest exit {status})"
    print(f"{mutation.name}: {mutation.what}: {verdict}", flush=True)
    return caught


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", metavar="NAME", help="mutations to check (default: all)")
    parser.add_argument("--list", action="store_true", help="list the mutations and their tests")
    args = parser.parse_args(argv)
    known = {m.name: m for m in MUTATIONS}
    unknown = [name for name in args.names if name not in known]
    if unknown:
        print(f"unknown mutation(s): {', '.join(unknown)}; known: {', '.join(known)}", file=sys.stderr)
        return 2
    chosen = [known[name] for name in args.names] or list(MUTATIONS)
    if args.list:
        for m in chosen:
            print(f"{m.name}: {m.what} ({m.path}); tests: {' '.join(m.tests)}")
        return 0
    results = [check(m) for m in chosen]
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
