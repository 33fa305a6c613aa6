"""`probeless synth`: write a synthetic sequence with ground-truth poses and light."""

from __future__ import annotations

from app.errors import UserError
from core import synth


def run(args) -> int:
    if args.list or not args.name:
        for n in synth.SEQUENCES:
            print(n)
        return 0
    if args.name not in synth.SEQUENCES:
        raise UserError(f"unknown sequence {args.name!r}; known: {', '.join(synth.SEQUENCES)}")
    if not args.out:
        raise UserError("synth: give an output folder: probeless synth NAME OUT")
    w, h = args.size
    synth.generate(args.name, args.out, albedo=args.albedo, frames=args.frames, size=(w, h),
                   seed=args.seed, progress=True)
    print(f"wrote {args.name} ({args.albedo}, {args.frames} frames, {w}x{h}) to {args.out}")
    return 0
