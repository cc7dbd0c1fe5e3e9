"""Thin entrypoint: build the template prior shipped as img2prog/data/template_prior.json.

    python pipelines/build_template_prior.py --count 20000 --seed 424242

Samples ``--count`` canonical labels of every category and stores, per category, the
argument ranges of each kind of block and the block-kind multisets of whole programs
(:mod:`img2prog.data.prior`).  Inference uses it to choose among programs that draw
their input exactly.  About 2 minutes per 10,000 labels on 2 cores.
"""
import argparse
import sys

from img2prog.data.prior import PRIOR_PATH, build_prior, save_prior


def entrypoint() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=20000, help="labels per category")
    p.add_argument("--seed", type=int, default=424242)
    p.add_argument("--out", default=str(PRIOR_PATH))
    a = p.parse_args()
    prior = build_prior(a.count, seed=a.seed, progress=True)
    prior.meta["command"] = f"python pipelines/build_template_prior.py --count {a.count} --seed {a.seed}"
    save_prior(prior, a.out)
    n = sum(len(c.programs) for c in prior.categories.values())
    print(f"template prior: {n} program kinds over {len(prior.categories)} categories -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(entrypoint())
