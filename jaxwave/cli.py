"""The ``jaxwave`` command."""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv=None):
    parser = argparse.ArgumentParser(prog="jaxwave", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="engine demo: Hertz collisions and a settling column")
    demo.add_argument("--out", type=Path, default=Path("jaxwave-demo"), help="output folder")
    args = parser.parse_args(argv)
    if args.command == "demo":
        from .demo import main as demo_main
        demo_main(args.out)


if __name__ == "__main__":
    main()
