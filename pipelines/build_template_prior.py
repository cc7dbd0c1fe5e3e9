"""Thin entrypoint: build the template prior shipped as img2prog/data/template_prior.json.

    python pipelines/build_template_prior.py --count 60000 --seed 424242 --workers 2

Samples ``--count`` canonical labels of every category and stores, per category, the
argument ranges of each kind of block and the block-kind multisets of whole programs
(:mod:`img2prog.data.prior`).  Inference uses it to choose among programs that draw
their input exactly.  ``--workers`` shares the categories out among processes (the
same prior).  The shipped one: 26 minutes on a 2-core Intel Xeon in two processes, the
chairs in one (earlier builds: 27 CPU-minutes, 21 minutes in two processes).
"""
import argparse
import sys

from img2prog.data.prior import PRIOR_PATH, build_prior, save_prior


def entrypoint() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=60000, help="labels per category")
    p.add_argument("--seed", type=int, default=424242)
    p.add_argument("--out", default=str(PRIOR_PATH))
    p.add_argument("--workers", type=int, default=1, help="processes (categories shared out among them)")
    a = p.parse_args()
    if a.count < 1 or a.workers < 1:
        p.error(f"--count and --workers: expected counts >= 1, got {a.count} and {a.workers}")
    prior = build_prior(a.count, seed=a.seed, progress=True, workers=a.workers)
    prior.meta["command"] = f"python pipelines/build_template_prior.py --count {a.count} --seed {a.seed}"
    save_prior(prior, a.out)
    n = sum(len(c.programs) for c in prior.categories.values())
    print(f"template prior: {n} program kinds over {len(prior.categories)} categories -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(entrypoint())
