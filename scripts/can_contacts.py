"""Which parts of the operator touch placed cans or box rims in sort_cans, and when.

Runs the emulated operator (no cameras) and logs every new contact event of
the task's scoring (``rim_contact``, ``placed_object_contact``) with the
operator's phase, the touching body (a finger link, or the carried can) and,
for a placed can, the slot of its box it stands nearest to. Prints the counts,
most frequent first.

    python scripts/can_contacts.py --n-cans 6 --seeds 6
"""

from __future__ import annotations

import argparse
import collections
import sys

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-cans", type=int, default=None, help="cans per trial (default: the scale's)")
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--scale", default=None)
    args = ap.parse_args(argv)

    import uaf_mini
    from uaf_mini.dataset.metadata import episode_seed
    from uaf_mini.rollout import rollout
    from uaf_mini.sim import scene
    from uaf_mini.teleop.operator import OperatorAgent

    opts = {} if args.n_cans is None else {"n_cans": args.n_cans}
    env = uaf_mini.make_env("sort_cans", scale=args.scale, render_cameras=False, **opts)
    m, task = env.model, env.task
    agent = OperatorAgent(env)
    counts: collections.Counter = collections.Counter()
    update = task.update

    def slot_of(obj: str, data) -> str:
        box = next(p.box for p in task.progress if p.name == obj)
        rel = data.xpos[task.obj_body[obj]][:2] - task.box_centre[box]
        k = int(np.argmin([np.linalg.norm(rel - np.array(s)) for s in scene.BOX_SLOTS]))
        return "far slot" if scene.BOX_SLOTS[k][0] > 0 else "near slot"

    def logged_update(data):
        before = set(task._active_contacts)
        events = update(data)
        for event, actor, other in task._active_contacts - before:
            body = m.body(m.geom_bodyid[actor]).name
            who = "carried can" if body.startswith("can_") else body.split("_", 1)[1]
            what = slot_of(task.geom_obj[other], data) if other in task.geom_obj else "rim"
            counts[(event, agent.phase, who, what)] += 1
        return events

    task.update = logged_update
    for k in range(args.seeds):
        rollout(env, agent, episode_seed(0, k))
    env.close()
    total = sum(counts.values())
    per_trial = total / max(args.seeds, 1)
    print(f"{total} contact events over {args.seeds} trials of {env.n_cans} cans ({per_trial:.2f} per trial)")
    print(f"{'count':>5}  {'event':22s} {'phase':10s} {'touching':18s} touched")
    for (event, phase, who, what), n in counts.most_common():
        print(f"{n:5d}  {event:22s} {phase:10s} {who:18s} {what}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
