"""``python -m dagger_lightning drive --ckpt_path PATH``: the learner drives, a human takes over.

A window shows the track. The checkpoint's learner drives until an arrow key is
held; while one is, the human drives (left/right steer, up is gas, down brakes,
as in gymnasium's own CarRacing keyboard play). HG-DAgger's gate with a person
instead of the simulated one (``dagger/methods.py``): every state of a takeover is
recorded with the human's action as its label, and when an episode ends its
takeover states are committed to the run folder's aggregate as a human shard.
``fit --ckpt_path last`` in that folder keeps those shards and trains on them as
soon as it resumes (add rounds with ``--dagger.rounds`` if the run had finished).

The tracks are the run's own: the training seeds of the round the run would
collect next, in the block reserved for a human (``seeds.human_seeds``). Escape
or closing the window ends the session after committing the episode in progress.
``--keys FILE`` posts scripted key events (JSON ``[[step, "press"|"release",
"left"|"right"|"up"|"down"], ...]``) into the same event queue as the keyboard:
that is how the test drives it headless (``SDL_VIDEODRIVER=dummy``) or under Xvfb.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

GAS, BRAKE = 1.0, 0.8  # what a held key gives (gymnasium's keyboard play uses the same)
KEY_NAMES = ("left", "right", "up", "down")


def human_action(held: set[str]) -> np.ndarray:
    """The action of the arrow keys held."""
    steer = float("right" in held) - float("left" in held)
    return np.array([steer, GAS * ("up" in held), BRAKE * ("down" in held)], dtype=np.float32)


def _read_script(path: Path | None) -> dict[int, list[tuple[str, str]]]:
    """Scripted key events by step, checked in one sentence."""
    if path is None:
        return {}
    try:
        events = json.loads(Path(path).read_text())
        script: dict[int, list[tuple[str, str]]] = {}
        for step, kind, key in events:
            if kind not in ("press", "release") or key not in KEY_NAMES or int(step) < 0:
                raise ValueError
            script.setdefault(int(step), []).append((kind, key))
    except (OSError, ValueError, TypeError) as error:
        raise ValueError(
            f"--keys {str(path)!r} is not a list of [step, 'press'|'release', one of {', '.join(KEY_NAMES)}] "
            f"({type(error).__name__})."
        ) from None
    return script


def _dagger_state(ckpt_path: Path) -> dict:
    import torch

    state = torch.load(ckpt_path, map_location="cpu", weights_only=True)
    return next((v for k, v in state.get("callbacks", {}).items() if "DAggerCallback" in k), {})


def drive(
    ckpt_path: str | Path,
    run_dir: str | Path | None = None,
    episodes: int = 1,
    palette: str = "normal",
    max_episode_steps: int = 1000,
    fps: int = 50,
    keys: str | Path | None = None,
    screenshot: str | Path | None = None,
) -> dict:
    """Drive ``episodes`` tracks with the learner and the keyboard; a summary of what was recorded."""
    from dagger_lightning.dagger.methods import load_learner
    from dagger_lightning.envs.palettes import check_palette
    from dagger_lightning.runfolder import HISTORY_FILE, RunLock

    ckpt_path = Path(ckpt_path)
    if not ckpt_path.is_file():
        raise FileNotFoundError(f"--ckpt_path {str(ckpt_path)!r} does not exist; pass a checkpoint `fit` wrote.")
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}.")
    check_palette(palette)
    script = _read_script(keys)
    policy = load_learner(ckpt_path)
    run = Path(run_dir) if run_dir else ckpt_path.resolve().parent.parent
    if not (run / HISTORY_FILE).is_file():
        raise FileNotFoundError(
            f"{str(run)!r} is not a run folder (it has no {HISTORY_FILE}); pass --run RUN, the folder `fit` wrote."
        )
    lock = RunLock(run, advice="then drive").acquire()
    try:
        return _drive(policy, ckpt_path, run, episodes, palette, max_episode_steps, fps, script, screenshot)
    finally:
        lock.release()


def _drive(policy, ckpt_path: Path, run: Path, episodes: int, palette: str, max_episode_steps: int, fps: int,
           script: dict, screenshot) -> dict:  # fmt: skip
    import pygame

    from dagger_lightning.dagger.rollout import env_factory
    from dagger_lightning.data.store import AggregateStore, EpisodeRecord
    from dagger_lightning.runfolder import DATA_DIRNAME
    from dagger_lightning.seeds import human_seeds

    dagger = _dagger_state(ckpt_path)
    round_index = int(dagger.get("collected_rounds", 0))
    store = AggregateStore(run / DATA_DIRNAME, action_set=asdict(policy.action_set))
    taken = {s["name"] for s in store.shards()}
    first = next(i for i in range(10_000) if store.human_shard_name(round_index, i) not in taken)
    seeds = human_seeds(int(dagger.get("seed", 0)), round_index, first + episodes)[first:]
    env = env_factory(palette, max_episode_steps, render_mode="rgb_array")()
    pygame.display.init()  # not pygame.init(): no audio device is needed (or present on a server)
    pygame.font.init()
    codes = {pygame.K_LEFT: "left", pygame.K_RIGHT: "right", pygame.K_UP: "up", pygame.K_DOWN: "down"}
    by_name = {name: code for code, name in codes.items()}
    window = font = None
    clock = pygame.time.Clock()
    held: set[str] = set()
    summary = {"run": str(run), "round": round_index, "episodes": [], "screenshot": None}
    quit_requested = False
    try:
        for k, seed in enumerate(seeds):
            obs, info = env.reset(seed=seed)
            rows: dict[str, list] = {"frames": [], "actions": [], "steps": [], "rewards": []}
            total, step, done, terminated = 0.0, 0, False, False
            while not done:
                for kind, name in script.get(step, []) if k == 0 else []:
                    event = pygame.KEYDOWN if kind == "press" else pygame.KEYUP
                    pygame.event.post(pygame.event.Event(event, key=by_name[name]))
                for event in pygame.event.get():
                    if event.type == pygame.QUIT or (event.type == pygame.KEYDOWN and event.key == pygame.K_ESCAPE):
                        quit_requested = True
                    elif event.type in (pygame.KEYDOWN, pygame.KEYUP) and event.key in codes:
                        (held.add if event.type == pygame.KEYDOWN else held.discard)(codes[event.key])
                human = bool(held)
                if human:
                    action = human_action(held)
                    rows["frames"].append(np.array(obs))
                    rows["actions"].append(action)
                    rows["steps"].append(step)
                else:
                    # A forward-training learner acts by the step (methods.SegmentedPolicy).
                    by_step = hasattr(policy, "act_at")
                    action = (policy.act_at(obs[None], np.array([step])) if by_step else policy.act(obs[None]))[0]
                    if not policy.action_set.predicts_pedals:  # cruise control, as in the rollouts
                        action[1:] = info["expert_action"][1:]
                obs, reward, terminated, truncated, info = env.step(action)
                total += float(reward)
                if human:
                    rows["rewards"].append(float(reward))
                frame = env.render()
                if window is None:
                    window = pygame.display.set_mode(frame.shape[1::-1])
                    pygame.display.set_caption("dagger_lightning drive: hold the arrow keys to take over")
                    font = pygame.font.Font(None, 30)
                window.blit(pygame.surfarray.make_surface(frame.swapaxes(0, 1)), (0, 0))
                label = f"{'HUMAN' if human else 'learner'}  track {k + 1}/{len(seeds)}  return {total:.0f}"
                window.blit(font.render(label, True, (255, 255, 0) if human else (255, 255, 255)), (10, 10))
                pygame.display.flip()
                if human and screenshot and summary["screenshot"] is None and len(rows["frames"]) >= 10:
                    Path(screenshot).parent.mkdir(parents=True, exist_ok=True)
                    pygame.image.save(window, str(screenshot))
                    summary["screenshot"] = str(screenshot)
                if fps:
                    clock.tick(fps)
                step += 1
                done = terminated or truncated or quit_requested
            if rows["frames"]:
                actions = np.stack(rows["actions"])
                record = EpisodeRecord.labelled(
                    frames=np.stack(rows["frames"]), expert_actions=actions, labels=policy.action_set.encode(actions),
                    learner_acted=np.zeros(len(actions), bool), seed=seed, palette=palette, round=round_index,
                    steps=np.array(rows["steps"]), rewards=np.array(rows["rewards"], np.float32),
                    final_frame=np.array(obs), terminated=bool(terminated), length=step,
                )  # fmt: skip
                store.append([record], round_index, episode_index=first + k, human=True)
            summary["episodes"].append({"seed": seed, "return": total, "steps": step,
                                        "human_steps": len(rows["frames"])})  # fmt: skip
            if quit_requested:
                break
    finally:
        env.close()
        pygame.quit()
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m dagger_lightning drive",
        description="The learner drives; hold the arrow keys to take over. Your takeovers are recorded as "
        "labelled data in the run folder, and `fit --ckpt_path last` there trains on them.",
    )
    parser.add_argument("--ckpt_path", required=True, help="a checkpoint `fit` wrote (last.ckpt, best.ckpt)")
    parser.add_argument("--run", default=None, help="the run folder to record into (default: the checkpoint's)")
    parser.add_argument("--episodes", type=int, default=1, help="tracks to drive (default 1)")
    parser.add_argument("--palette", default="normal", help="the track's colours (default normal)")
    parser.add_argument("--max_episode_steps", type=int, default=1000, help="steps per track (default 1000)")
    parser.add_argument("--fps", type=int, default=50, help="frames per second, 0 = as fast as it goes (default 50)")
    parser.add_argument("--keys", default=None, help="a JSON file of scripted key events (headless tests, demos)")
    parser.add_argument("--screenshot", default=None, help="save the window at the 10th step of the first takeover")
    args = parser.parse_args(argv)
    try:
        summary = drive(args.ckpt_path, args.run, args.episodes, args.palette, args.max_episode_steps, args.fps,
                        args.keys, args.screenshot)  # fmt: skip
    except (ValueError, FileNotFoundError, RuntimeError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    human = sum(e["human_steps"] for e in summary["episodes"])
    print(json.dumps(summary, indent=1))
    run = summary["run"]
    resume = f"fit --config {run}/config.yaml --trainer.default_root_dir {run} --ckpt_path last"
    print(f"{human} takeover states recorded in {run}/data (round {summary['round']}); `{resume}` trains on them.")
    return 0
