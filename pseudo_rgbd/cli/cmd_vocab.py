"""`pseudo-rgbd vocab`: build or inspect a bag-of-binary-words vocabulary (place recognition)."""

from __future__ import annotations

import time

from ..errors import ConfigError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "vocab",
        help="build / inspect the ORB bag-of-words vocabulary used for loop closing and relocalisation",
        description="Build a DBoW2-style vocabulary (hierarchical k-majority on ORB descriptors, Hamming, "
                    "tf-idf) from images, or print what a vocabulary file holds.",
    )
    sub = p.add_subparsers(dest="vocab_cmd", metavar="ACTION")
    b = sub.add_parser("build", help="train a vocabulary from images / sequences",
                       description="Train a vocabulary. INPUTS: image files, image folders, sequences (video, TUM, "
                                   "KITTI, 7-Scenes; PATH@START:STOP:STEP selects frames) or synthetic "
                                   "sequences synth:KIND:N[:WxH[:SEED]] (e.g. synth:room:300:640x480).")
    b.add_argument("inputs", nargs="+", metavar="INPUT", help="images, folders, sequences or synth:KIND:N specs")
    b.add_argument("--out", required=True, help="output .npz file")
    b.add_argument("--k", type=int, default=10, help="branching factor (default 10)")
    b.add_argument("--levels", type=int, default=5, help="depth L of the tree (default 5)")
    b.add_argument("--features", type=int, default=1000, help="ORB features per image (default 1000)")
    b.add_argument("--every", type=int, default=1, help="use every N-th frame of a sequence (default 1)")
    b.add_argument("--max-width", type=int, default=0, help="resize wider images to this width (default: no)")
    b.add_argument("--iters", type=int, default=10, help="k-majority iterations per level (default 10)")
    b.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    b.set_defaults(func=run_build)
    i = sub.add_parser("info", help="print the parameters of a vocabulary file")
    i.add_argument("file", help="vocabulary .npz")
    i.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run_build(args) -> int:
    from ..slam.loop.vocab_data import collect_descriptors
    from ..synth import generate
    from ..slam.loop.vocabulary import train_vocabulary

    if args.k < 2 or args.levels < 1:
        raise ConfigError(f"--k {args.k} --levels {args.levels}: expected k >= 2 and levels >= 1")
    if args.every < 1 or args.features < 1:
        raise ConfigError("--every and --features: expected positive integers")
    if not str(args.out).endswith(".npz"):
        raise ConfigError(f"--out {args.out}: expected a .npz file name")
    t0 = time.time()
    desc, ids = collect_descriptors(args.inputs, args.features, args.every, args.max_width, generate=generate)
    t1 = time.time()
    meta = {"inputs": list(args.inputs), "features": args.features, "every": args.every,
            "max_width": args.max_width}
    voc = train_vocabulary(desc, ids, args.k, args.levels, seed=args.seed, iters=args.iters, meta=meta,
                           progress=True)
    voc.save(args.out)
    print(f"wrote {args.out}: {voc.n_words} words (k={args.k}, L={args.levels}) from {len(desc)} descriptors of "
          f"{int(ids.max()) + 1} images; features {t1 - t0:.1f} s, training {time.time() - t1:.1f} s")
    return 0


def run_info(args) -> int:
    from pathlib import Path

    from ..slam.loop.vocabulary import Vocabulary

    voc = Vocabulary.load(args.file)
    size = Path(args.file).stat().st_size
    print(f"{args.file}: {voc.n_words} words, k={voc.k}, L={voc.levels}, direct index level {voc.di_level}, "
          f"{size / 1e6:.2f} MB")
    for key, val in voc.meta.items():
        print(f"  {key}: {val}")
    return 0
