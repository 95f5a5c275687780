"""Average the weights of crop pose network checkpoints fine-tuned from one start (a "uniform soup":
runs from the same checkpoint stay in one basin, and their mean is often better than either).
Writes OUT/checkpoint.pt with the mean weights (the optimiser state dropped; the step, time and
network description of the first checkpoint) and copies the first run's args.json beside it, so
that `ship.sh --crop OUT` and `pilot_crops.py --export` read it like a run.

    python training/soup.py OUT RUN_DIR_1 RUN_DIR_2 [...]
"""
import os
import shutil
import sys

import torch


def main() -> None:
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    out, runs = sys.argv[1], sys.argv[2:]
    cks = [torch.load(os.path.join(r, "checkpoint.pt"), weights_only=False) for r in runs]
    first = cks[0]
    for r, ck in zip(runs, cks):
        if ck["model"].keys() != first["model"].keys() or ck["norm"] != first["norm"]:
            raise SystemExit(f"{r}: not the same network as {runs[0]} (tensors or input normalisation differ)")
    mean = {k: sum(ck["model"][k].double() for ck in cks) / len(cks) for k in first["model"]}
    model = {k: v.to(first["model"][k].dtype) for k, v in mean.items()}
    os.makedirs(out, exist_ok=True)
    soup = {k: v for k, v in first.items() if k != "opt"}
    soup["model"] = model
    soup["soup_of"] = [os.path.normpath(r) for r in runs]
    torch.save(soup, os.path.join(out, "checkpoint.pt"))
    shutil.copy(os.path.join(runs[0], "args.json"), os.path.join(out, "args.json"))
    print(f"{out}/checkpoint.pt: the mean of {len(cks)} checkpoints ({', '.join(runs)})")


if __name__ == "__main__":
    main()
