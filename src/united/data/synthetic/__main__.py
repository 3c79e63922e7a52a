"""CLI: generate the synthetic dataset, or draw one stored frame (``--show``)."""

from __future__ import annotations

import argparse

from united.data.schema import SchemaError
from united.data.synthetic.render import RenderConfig
from united.data.synthetic.rigs import RIGS
from united.data.synthetic.storage import DatasetSettings, generate_dataset


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m united.data.synthetic", description=__doc__)
    p.add_argument("--out", required=True, help="dataset directory (or PNG path with --show)")
    p.add_argument("--scenes", type=int, default=48)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rig", choices=sorted(RIGS), default="nuscenes6")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--image-size", type=int, nargs=2, default=(96, 192), metavar=("H", "W"))
    for flag in ("lighting", "noise", "occlusion"):
        p.add_argument(f"--{flag}", action="store_true", help=f"robustness: {flag} perturbation")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a world of other settings in --out (the same settings are kept without it)",
    )
    p.add_argument("--show", metavar="DIR", help="draw one frame of the dataset in DIR to --out")
    p.add_argument("--scene", default=None)
    p.add_argument("--frame", type=int, default=0)
    args = p.parse_args(argv)
    if args.show:
        from united.data.synthetic.show import show_frame

        print(show_frame(args.show, args.out, args.scene, args.frame))
        return
    if args.scenes < 1 or args.frames < 1 or min(args.image_size) < 8:
        p.error("--scenes and --frames must be >= 1 and --image-size at least 8 8")
    render = RenderConfig(lighting=args.lighting, noise=args.noise, occlusion=args.occlusion)
    settings = DatasetSettings(args.scenes, args.seed, args.rig, args.frames, tuple(args.image_size), render)
    try:
        print(generate_dataset(args.out, settings, args.workers, overwrite=args.overwrite))
    except (FileExistsError, NotADirectoryError, SchemaError) as err:  # --out holds something else
        p.error(str(err))


if __name__ == "__main__":
    main()
