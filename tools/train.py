#!/usr/bin/env python3
"""Train CGI-Stereo on synthetic stereo pairs (tools/synthetic_stereo.py).

    python tools/train.py --out /work/runs/synth --iters 20000      # resumes if --out has a checkpoint

Loss as in the authors' code: smooth L1 on the full-resolution disparity
(weight 1.0) and on the quarter-resolution one (weight 0.3, against the
nearest-downsampled ground truth), over pixels with 0 < gt < maxdisp; Adam.
The learning rate (warm-up then cosine) and the data (sample seed = seed +
step * batch + i) are functions of the step, so a resumed run continues
exactly where it stopped. A checkpoint (release format plus optimizer state)
is written atomically every --ckpt-minutes and at the end; validation EPE,
bad-1 and bad-3 on held-out synthetic pairs (seeds from 1e9) go to log.jsonl.
Uses CUDA when available.
"""

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cgi_stereo import CGIStereo  # noqa: E402
from cgi_stereo.checkpoint import PREFIX, strip_prefix  # noqa: E402
from cgi_stereo.model import normalise  # noqa: E402
from synthetic_stereo import make_pair  # noqa: E402

VAL_SEED = 1_000_000_000


def batch(seeds, h, w, maxdisp, difficulty, device):
    pairs = [make_pair(s, h, w, maxdisp, difficulty) for s in seeds]
    t = lambda k: torch.from_numpy(np.stack([p[k] for p in pairs]))  # noqa: E731
    left = normalise(t("left").permute(0, 3, 1, 2)).to(device)
    right = normalise(t("right").permute(0, 3, 1, 2)).to(device)
    return left, right, t("disp").to(device)


def lr_at(step, args):
    if step < args.warmup:
        return args.lr * (step + 1) / args.warmup
    frac = (step - args.warmup) / max(1, args.iters - args.warmup)
    return args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, frac))))


def difficulty_at(step, args):
    """Curriculum: simpler scenes first (fewer objects, milder photometry)."""
    return min(1.0, 0.3 + 0.7 * step / max(1, args.curriculum * args.iters))


def loss_fn(outputs, gt, maxdisp):
    full, quarter = outputs
    gt_q = gt[:, ::4, ::4]
    mask, mask_q = (gt > 0) & (gt < maxdisp), (gt_q > 0) & (gt_q < maxdisp)
    return 1.0 * F.smooth_l1_loss(full[mask], gt[mask]) + 0.3 * F.smooth_l1_loss(quarter[mask_q], gt_q[mask_q])


@torch.no_grad()
def validate(model, args, device):
    model.eval()
    errs = []
    for i in range(0, args.val_pairs, 4):
        seeds = range(VAL_SEED + i, VAL_SEED + min(i + 4, args.val_pairs))
        left, right, gt = batch(seeds, args.crop_h, args.crop_w, args.maxdisp, 1.0, device)
        pred = model(left, right)
        valid = (gt > 0) & (gt < args.maxdisp)
        errs.append((pred - gt).abs()[valid].cpu())
    model.train()
    e = torch.cat(errs)
    return {"val_epe": e.mean().item(), "val_bad1": (e > 1).float().mean().item() * 100, "val_bad3": (e > 3).float().mean().item() * 100}


def save(path, model, opt, step, elapsed, args):
    tmp = path + ".tmp"
    state = {PREFIX + k: v for k, v in model.state_dict().items()}
    torch.save({"model": state, "optimizer": opt.state_dict(), "step": step, "elapsed_s": elapsed, "args": vars(args)}, tmp)
    os.replace(tmp, path)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="run directory (checkpoints, log.jsonl)")
    p.add_argument("--iters", type=int, default=20000)
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--crop", default="128x256", help="HxW training crop")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--curriculum", type=float, default=0.4, help="fraction of iters to reach full difficulty")
    p.add_argument("--maxdisp", type=int, default=192)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--val-every", type=int, default=1000)
    p.add_argument("--val-pairs", type=int, default=48)
    p.add_argument("--ckpt-minutes", type=float, default=5.0)
    p.add_argument("--log-every", type=int, default=50)
    args = p.parse_args()
    args.crop_h, args.crop_w = (int(v) for v in args.crop.lower().split("x"))
    torch.set_num_threads(args.threads)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    os.makedirs(args.out, exist_ok=True)
    ckpt_path = os.path.join(args.out, "latest.ckpt")
    log = open(os.path.join(args.out, "log.jsonl"), "a")

    torch.manual_seed(args.seed)
    model = CGIStereo(args.maxdisp).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr, betas=(0.9, 0.999))
    step, elapsed = 0, 0.0
    if os.path.exists(ckpt_path):
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(strip_prefix(ckpt["model"]), strict=True)
        opt.load_state_dict(ckpt["optimizer"])
        step, elapsed = ckpt["step"], ckpt["elapsed_s"]
        print(f"resumed from step {step} ({elapsed / 3600:.2f} h trained)", flush=True)
    model.train()

    last_ckpt = time.time()
    t0, window_loss, window_epe, window_n = time.time(), 0.0, 0.0, 0
    while step < args.iters:
        for g in opt.param_groups:
            g["lr"] = lr_at(step, args)
        seeds = range(args.seed * 10_000_000 + step * args.batch, args.seed * 10_000_000 + (step + 1) * args.batch)
        left, right, gt = batch(seeds, args.crop_h, args.crop_w, args.maxdisp, difficulty_at(step, args), device)
        outputs = model(left, right)
        loss = loss_fn(outputs, gt, args.maxdisp)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        with torch.no_grad():
            valid = (gt > 0) & (gt < args.maxdisp)
            window_epe += (outputs[0] - gt).abs()[valid].mean().item()
        window_loss += loss.item()
        window_n += 1
        now = time.time()
        if step % args.log_every == 0 or step == args.iters:
            dt = now - t0
            elapsed += dt
            rec = {"step": step, "loss": window_loss / window_n, "train_epe": window_epe / window_n, "lr": lr_at(step - 1, args),
                   "s_per_step": dt / window_n, "elapsed_h": elapsed / 3600, "difficulty": difficulty_at(step - 1, args)}
            if step % args.val_every == 0 or step == args.iters:
                rec.update(validate(model, args, device))
            log.write(json.dumps(rec) + "\n")
            log.flush()
            print(json.dumps(rec), flush=True)
            t0, window_loss, window_epe, window_n = time.time(), 0.0, 0.0, 0
        if now - last_ckpt > args.ckpt_minutes * 60 or step == args.iters:
            # `elapsed` is only advanced at log points; checkpoint at the last one.
            save(ckpt_path, model, opt, step, elapsed + (time.time() - t0), args)
            last_ckpt = time.time()
    print(f"done: {step} steps, {elapsed / 3600:.2f} h", flush=True)


if __name__ == "__main__":
    main()
