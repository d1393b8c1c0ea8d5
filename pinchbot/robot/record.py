"""Kinesthetic demonstrations: a person guides the robot to each pinch; the store ``pinchbot train`` reads.

Per pinch: the robot is in hand-guiding mode at the observation pose; the person guides the open
fingers around the wall and answers the prompt (``n``); the gripper closes with the force limit until
the clay stops it; the pinch (TCP, Euler angles, final gap) is read from the robot's state; the robot
waits, opens, retracts 5.5 cm along the tool axis, returns to the observation pose (all checked by
the safety limits) and the cameras capture the cloud. Keys: ``n`` next pinch, ``u`` undo last, ``e``
end episode, ``a`` abort.

On disk (``OUT`` = ``demos.zarr``): every pinch is journaled atomically the moment it is done, in
``demos.zarr.journal/ep007/`` (:class:`~pinchbot.robot.journal.StepJournal`: cloud after the pinch,
the action); when an episode ends, ``OUT`` is rewritten atomically (``EpisodeStoreWriter``) with every
ended episode, so ``OUT`` is always a complete store ``pinchbot train`` accepts, and a killed session
loses nothing: the unfinished episode's pinches are readable (:func:`read_recording`) and the same
command continues it. Undo: the last pinch leaves the record; the simulator restores the clay, on the
rig the cameras capture the clay as it now is for the next pinch's state.

On ``--robot sim`` the prompt is answered by a :class:`ScriptedHand` (the demonstrator's actions,
played as a person would guide the arm) or by the keyboard.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Protocol

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.data.store_writer import write_episodes
from pinchbot.metrics import bowl_diameter_mm
from pinchbot.robot.interface import Robot, RobotError
from pinchbot.robot.journal import StepJournal
from pinchbot.robot.primitive import plan_release
from pinchbot.robot.safety import check_action, check_waypoints
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.utils.io import atomic_write_json
from pinchbot.utils.lock import FolderLock

KEYS = {"n": "next pinch", "u": "undo last", "e": "end episode", "a": "abort"}


class Prompter(Protocol):
    def ask(self, kind: str, message: str, keys: str, episode: int, pinch: int) -> str:
        """One key out of ``keys``; ``kind`` is "episode" (start one?) or "pinch"."""


class KeyboardPrompter:
    """The terminal: prints the message, reads one of the keys."""

    def ask(self, kind, message, keys, episode, pinch) -> str:
        while True:
            try:
                key = input(f"{message} [{'/'.join(keys)}]: ").strip().lower()[:1]
            except EOFError:  # stdin ended (a pipe, Ctrl-D): stop as an abort would
                raise ValueError(
                    f"end of input while waiting for one of the keys {'/'.join(keys)}; every finished "
                    "pinch is journaled: run the same command again to continue"
                ) from None
            if key in keys:
                return key
            print(f"  keys: {', '.join(f'{k} = {KEYS.get(k, k)}' for k in keys)}")


class KeyboardHand(KeyboardPrompter):
    """The simulator's keyboard "hand": after ``n`` the person types the pinch pose
    ``x y z Rx Ry Rz d`` (m, deg, m) and the arm is guided there; the squeeze stops at d."""

    def __init__(self, robot):
        self.robot = robot

    def ask(self, kind, message, keys, episode, pinch) -> str:
        key = super().ask(kind, message, keys, episode, pinch)
        while kind == "pinch" and key == "n":
            text = input("  pinch pose x y z Rx Ry Rz d [m, deg, m]: ")
            try:
                a = np.array([float(v) for v in text.replace(",", " ").split()], dtype=np.float64)
            except ValueError:
                a = np.zeros(0)
            if a.shape == (7,) and np.all(np.isfinite(a)):
                self.robot.guide_to(a[:3], a[3:6])
                self.robot.hand_stop_m = float(a[6])
                break
            print("  seven numbers, e.g. 0.655 0.012 0.118 2 0 95 0.012")
        return key


class ScriptedHand:
    """A scripted person for the simulator: episode k replays ``demonstrate(height, diameter, seed + k)``
    (at most ``max_pinches`` of its pinches), guiding the arm to each pose and saying where the squeeze
    stops; after ``episodes`` episodes it aborts."""

    def __init__(self, robot, height_m, diameter_m, seed=0, episodes=1, max_pinches=None, log=None):
        self.robot, self.height_m, self.diameter_m, self.seed = robot, height_m, diameter_m, seed
        self.episodes, self.max_pinches = episodes, max_pinches
        self._actions: dict[int, np.ndarray] = {}
        self.log = log

    def actions(self, episode: int) -> np.ndarray:
        if episode not in self._actions:
            a = demonstrate(self.height_m, self.diameter_m, self.seed + episode).actions
            self._actions[episode] = a[: self.max_pinches] if self.max_pinches else a
        return self._actions[episode]

    def ask(self, kind, message, keys, episode, pinch) -> str:
        if kind == "episode":
            return "n" if episode < self.episodes else "a"
        acts = self.actions(episode)
        if pinch >= len(acts):
            return "e"
        a = np.asarray(acts[pinch], dtype=np.float64)
        self.robot.guide_to(a[:3], a[3:6])
        self.robot.hand_stop_m = float(a[6])
        return "n"


def journal_root(out) -> Path:
    out = Path(out)
    return out.with_name(out.name + ".journal")


def _episode_dirs(out) -> list[Path]:
    root = journal_root(out)
    return sorted(p for p in root.glob("ep[0-9][0-9][0-9]") if p.is_dir()) if root.is_dir() else []


def journal_episode(folder: Path) -> Episode | None:
    """The episode journaled in ``folder`` (None without a pinch)."""
    j = StepJournal(folder)
    steps = j.entries()
    if not steps:
        return None
    meta = j.read_meta() or {}
    clouds = [j.read_array("initial_cloud")] + [j.arrays(e["index"])["cloud"] for e in steps]
    for i in range(len(clouds)):
        recaptured = j.read_array(f"recaptured_{i}")
        if recaptured is not None:
            clouds[i] = recaptured
    ended = (folder / "end.json").exists()
    info = {**meta.get("info", {}), "complete": ended}
    return Episode(
        clouds=np.stack(clouds),
        actions=np.array([e["action"][:7] for e in steps]),
        initial_height_m=float(meta.get("height_m", 0.0)),
        goal_diameter_m=bowl_diameter_mm(clouds[-1]) / 1000.0,
        seed=int(meta.get("seed", -1)),
        source=meta.get("source", "real"),
        info=info,
    )


def read_recording(out) -> tuple[list[Episode], Episode | None]:
    """(ended episodes, the unfinished one or None) of a recording session, from its journal."""
    ended, pending = [], None
    for d in _episode_dirs(out):
        ep = journal_episode(d)
        if (d / "end.json").exists():
            ended.append(ep)
        elif ep is not None:
            pending = ep
    return ended, pending


def write_store(out) -> Path | None:
    """Rewrite ``out`` atomically with every ended episode of the journal (None if there is none)."""
    ended, _ = read_recording(out)
    if not ended:
        return None
    attrs = {"collected_by": "pinchbot record (kinesthetic demonstrations)"}
    return write_episodes(out, ended, attrs=attrs, overwrite=True)


def record_demonstrations(
    robot: Robot, source, out, prompter, height_m: float, seed: int = 0, say=print
) -> Path | None:
    """Record episodes until the person aborts; returns the store (None if no episode ended)."""
    lock = FolderLock(out, "the recording").acquire()  # one session per store (its journal included)
    try:
        return _record_session(robot, source, out, prompter, height_m, seed, say)
    finally:
        lock.release()


def _record_session(robot: Robot, source, out, prompter, height_m: float, seed: int, say) -> Path | None:
    cfg = robot.config
    tag = "sim" if robot.name.startswith("sim") else "real"
    if Path(out).exists() and not journal_root(out).is_dir():
        # The store is rewritten from the journal after every episode: never over someone else's store.
        raise FileExistsError(
            f"{out} exists but is not a `pinchbot record` session (no {journal_root(out).name} beside it); "
            "choose another --out"
        )
    _check_session(out, _session_settings(robot, prompter, height_m, seed))
    recorded = 0
    try:
        while True:
            dirs = _episode_dirs(out)
            open_dirs = [d for d in dirs if not (d / "end.json").exists()]
            if open_dirs:
                folder = open_dirs[-1]
                k = int(folder.name[2:])
                journal = StepJournal(folder)
                say(f"resuming episode {k} after pinch {len(journal)}")
                _restore(robot, journal)
            else:
                k = int(dirs[-1].name[2:]) + 1 if dirs else 0
                msg = f"Episode {k}: put a fresh {height_m * 100:.1f} cm cylinder on the stage, then start"
                if prompter.ask("episode", msg, "na", k, 0) == "a":
                    if not recorded and k:
                        say(f"{out} already holds {k} episode(s) of these settings; nothing new recorded")
                    return Path(out) if Path(out).exists() else None
                journal = StepJournal(journal_root(out) / f"ep{k:03d}")
                robot.new_clay(height_m, seed + k)
                robot.move_to_observation()
                journal.write_meta(
                    {"height_m": height_m, "seed": seed + k, "source": tag, "info": {"robot": robot.name}}
                )
                journal.write_array("initial_cloud", source.observe(robot))
                _save_state(robot, journal, "initial")  # after the capture: its sampling state follows it
            while True:
                robot.set_hand_guiding(True)
                n = len(journal)
                msg = f"Episode {k}, pinch {n}: guide the open fingers to the wall, then"
                key = prompter.ask("pinch", msg, "nuea", k, n)
                robot.set_hand_guiding(False)
                if key == "n":
                    _pinch(robot, source, journal, cfg)
                elif key == "u":
                    _undo(robot, source, journal)
                elif key == "e":
                    if len(journal) == 0:
                        shutil.rmtree(journal.folder)
                    else:
                        atomic_write_json(journal.folder / "end.json", {"pinches": len(journal)})
                        path = write_store(out)
                        say(f"episode {k} ended after {len(journal)} pinches; {path} holds it")
                        recorded += 1
                    break
                else:
                    say(f"aborted; episode {k} stays in the journal ({len(journal)} pinches) to continue")
                    return Path(out) if Path(out).exists() else None
    finally:
        robot.stop()


SESSION = "session.json"


def _session_settings(robot: Robot, prompter, height_m: float, seed: int) -> dict:
    """What a recording folder's episodes were recorded with (the scripted hand's goal included; how many
    episodes is not: a later session may add more)."""
    settings = {"robot": robot.name, "height_m": float(height_m), "seed": int(seed)}
    if isinstance(prompter, ScriptedHand):
        settings.update(hand="scripted", diameter_m=float(prompter.diameter_m))
        settings["max_pinches"] = prompter.max_pinches
    settings["robot_config"] = json.loads(json.dumps(asdict(robot.config)))
    return settings


def _check_session(out, settings: dict) -> None:
    """Record ``settings`` beside the journal of a new session; refuse a session of other settings."""
    path = journal_root(out) / SESSION
    try:
        old = json.loads(path.read_text())
    except FileNotFoundError:
        journal_root(out).mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, settings)
        return
    except ValueError:
        raise ValueError(f"{path}: not valid JSON; move it away to record into {out} again") from None
    if old != settings:
        diff = [k for k in sorted(set(old) | set(settings)) if old.get(k) != settings.get(k)]
        shown = ", ".join(
            k if isinstance(old.get(k), dict) else f"{k}: {old.get(k)!r} -> {settings.get(k)!r}" for k in diff
        )
        raise ValueError(
            f"{out} was recorded with other settings ({shown}); use another --out, or the same settings "
            "to continue it"
        )


def _pinch(robot: Robot, source, journal: StepJournal, cfg) -> None:
    p = cfg.primitive
    d = robot.grasp(p.teach_close_width_m, p.close_speed_m_s, p.force_n)
    pose = robot.state()
    action = [*pose.position_m, *pose.euler_deg, d]
    tail, refused, _ = check_waypoints(plan_release(action, p), cfg.safety, pose)
    if refused:
        robot.stop()
        raise RobotError(
            f"the way back from this pinch is refused ({'; '.join(refused)}); guide the arm out by hand"
        )
    robot.execute(tail)
    cloud = source.observe(robot)
    check = check_action(action, cfg, pose)
    entry = {"status": "executed", "action": [*action, -1.0], "warnings": check.refused + check.clipped}
    arrays = {"cloud": cloud}
    snap = getattr(robot, "snapshot", None)
    if snap is not None:
        s = snap()
        arrays["sim_occ"], entry["sim_meta"] = s["occ"], s["meta"]
    journal.append(entry, arrays)


def _undo(robot: Robot, source, journal: StepJournal) -> None:
    if journal.drop_last() is None:
        return
    n = len(journal)
    if getattr(robot, "restore", None) is not None:
        _restore(robot, journal)
    else:
        robot.move_to_observation()
        journal.write_array(f"recaptured_{n}", source.observe(robot))


def _save_state(robot, journal: StepJournal, name: str) -> None:
    snap = getattr(robot, "snapshot", None)
    if snap is not None:
        s = snap()
        journal.write_array(f"{name}_occ", s["occ"])
        atomic_write_json(journal.folder / f"{name}_sim_meta.json", s["meta"])


def _restore(robot, journal: StepJournal) -> None:
    """Put the simulator's clay back to the journal's last state (the rig's clay is simply there)."""
    if getattr(robot, "restore", None) is None:
        robot.move_to_observation()
        return
    steps = journal.entries()
    if steps:
        occ, meta = journal.arrays(steps[-1]["index"])["sim_occ"], steps[-1]["sim_meta"]
    else:
        occ = journal.read_array("initial_occ")
        meta = json.loads((journal.folder / "initial_sim_meta.json").read_text())
    robot.restore({"occ": occ, "meta": meta, "pose": robot.state()})
    robot.move_to_observation()
