"""Thin entrypoint: copy a trained checkpoint into the package as fp16 shipped weights.

    python pipelines/ship_weights.py generator RUN/best.pt --eval eval.json --command "img2prog train ..."
    python pipelines/ship_weights.py generator RUN/best.pt --name generator_second ...   (the second generator)
    python pipelines/ship_weights.py generator RUN/best.pt --name completion --int8 ...  (int8 + a scale per row)

Keeps the state_dict (fp16), the training config, the evaluation printed by
`img2prog evaluate` (``--eval``, a JSON file) and the exact training command.
"""
import argparse
import json
import sys

from img2prog.inference import shipped_weights
from img2prog.training.checkpoint import load_checkpoint, save_checkpoint


def entrypoint() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=["generator", "executor", "sketch", "voxel"])
    p.add_argument("checkpoint")
    p.add_argument("--eval", required=True, help="JSON written by `img2prog evaluate ... --json`")
    p.add_argument("--command", required=True, help="the exact training command")
    p.add_argument("--name", help="file name in the package's weights/, without .pt (default: the kind)")
    p.add_argument("--int8", action="store_true", help="large tensors as int8 with a scale per row (half of fp16)")
    a = p.parse_args()
    ck = load_checkpoint(a.checkpoint, kind=a.kind)
    with open(a.eval) as f:
        metrics = json.load(f)
    out = shipped_weights(a.name or a.kind)
    save_checkpoint(out, kind=a.kind, model=ck["model"], config=ck["config"], metrics=metrics,
                    extra={"step": ck.get("step"), "command": a.command}, half=True, int8=a.int8)
    print(f"shipped {a.checkpoint} (step {ck.get('step')}) -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(entrypoint())
