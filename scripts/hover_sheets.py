"""Contact sheets of evaluated trials, to label them by eye (the hovering chapter's check of its detector).

Replays trials of a finished evaluation with its checkpoint (``uaf_mini.evaluation.replay``) and
writes, per trial, one PNG of close-up views of the object (from the side and the front) every
``--every`` control ticks, each frame stamped with its time. The sheets show nothing of the stall
detector, so that a label made from them does not lean on it. ``index.json`` lists the trials
with how far each replay came from the stored trajectory (0: it is the evaluated trial).

    python scripts/hover_sheets.py --eval data/course_eval/cube_in_box/priv60_s0 --trials 0-9 \\
        --checkpoint runs/course/train/cube_in_box/priv60_s0/final --out runs/hover_sheets/priv60_s0
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _trials(text: str) -> list[int]:
    """``0-9`` or ``0,3,7`` (or both, comma-separated) as a list of indices."""
    out: list[int] = []
    try:
        for part in text.split(","):
            a, _, b = part.partition("-")
            out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give trial indices as 0-9 or 0,3,7") from None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", type=Path, required=True, help="an evaluation folder written by uaf eval")
    ap.add_argument("--checkpoint", type=Path, default=None, help="default: the one its eval.json names")
    ap.add_argument("--trials", type=_trials, required=True, help="trial indices, e.g. 0-9")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--every", type=int, default=10, help="control ticks between frames (default 10)")
    ap.add_argument("--columns", type=int, default=4)
    ap.add_argument(
        "--examples",
        type=_trials,
        default=None,
        help="also write examples.jpg: these trials, a row each, at --example-times (s), at half size",
    )
    ap.add_argument("--example-times", type=float, nargs="+", default=[0, 4, 6, 10, 20, 29], metavar="S")
    args = ap.parse_args(argv)
    if args.every < 1 or args.columns < 1:
        ap.error("--every and --columns must be at least 1")

    from PIL import Image

    from uaf_mini.evaluation.replay import contact_sheet, replay

    args.out.mkdir(parents=True, exist_ok=True)
    index, examples = [], {}
    print(f"replaying {len(args.trials)} trials of {args.eval} (whole groups) ...", file=sys.stderr)
    for r in replay(args.eval, args.trials, checkpoint=args.checkpoint, frame_every=args.every):
        name = f"trial_{r.trial:03d}_seed_{r.seed}.png"
        Image.fromarray(contact_sheet(r.frames, r.frame_dt, args.columns)).save(args.out / name)
        index.append(
            {
                "trial": r.trial,
                "seed": r.seed,
                "sheet": name,
                "frame_dt_s": r.frame_dt,
                "deviation_m": r.deviation_m,
            }
        )
        print(f"{name}: replay within {r.deviation_m:.2g} m of the stored trajectory", file=sys.stderr)
        if args.examples and r.trial in args.examples:
            ks = [min(round(t / r.frame_dt), len(r.frames) - 1) for t in args.example_times]
            examples[r.trial] = contact_sheet(
                [r.frames[k] for k in ks], r.frame_dt, len(ks), times=[k * r.frame_dt for k in ks]
            )
    if args.examples:
        import numpy as np

        rows = [examples[k] for k in args.examples if k in examples]
        strip = Image.fromarray(np.concatenate(rows, axis=0))
        strip.resize((strip.width // 2, strip.height // 2), Image.Resampling.LANCZOS).save(
            args.out / "examples.jpg", quality=85
        )
    (args.out / "index.json").write_text(
        json.dumps({"evaluation": str(args.eval), "trials": index}, indent=1)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
