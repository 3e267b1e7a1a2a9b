"""Do the SIMD pins make a build on a third CPU reproduce the committed pages?

Compares two rendered stage pages line by line (tags, scripts and progress lines dropped) and prints the lines
that differ; simd_pins_stages.csv holds the stage times of that rebuild.
"""

import argparse
from pathlib import Path

HERE_DIR = Path(__file__).parent


def run(args: argparse.Namespace) -> None:
    """Print the differing lines of two pages."""
    import difflib
    import html
    import re

    def lines(path: str) -> list[str]:
        """The page's non-empty text lines, tags and progress bars removed."""
        t = open(path).read()
        t = re.sub(r"<(script|style)[^>]*>.*?</\1>", "", t, flags=re.S)
        t = re.sub(r'src="data:[^"]*"', "", t)
        t = html.unescape(re.sub("<[^>]+>", "\n", t))
        return [re.sub(r"/tmp/rep\d+", "/tmp/REP", l.strip()) for l in t.splitlines() if l.strip() and "%|" not in l]

    a, b = lines(args.page_a), lines(args.page_b)

    d = [l for l in difflib.unified_diff(a, b, lineterm="", n=0) if l[:1] in "+-" and not l.startswith(("+++", "---"))]

    print(f"{args.page_b}: {len(a)} vs {len(b)} lines, {len(d)} differing")

    for l in d[:40]:
        print("  ", l[:200])


def main(argv: list[str] | None = None) -> None:
    """Parse the command line and run the experiment."""
    ap = argparse.ArgumentParser(
        prog="python -m experiments.simd_pins.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("page_a", help="a rendered stage page")
    ap.add_argument("page_b", help="the same stage page of another build")
    ap.set_defaults(func=run)
    args = ap.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
