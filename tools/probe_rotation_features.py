"""Does a trained network's head input carry the rotation? A probe on frozen features.

Runs a checkpoint over the training and validation splits (no augmentation), takes the input of
the pose heads (the fused per-point features) of every instance, pools it over the points (mean
and max), and fits a probe from the pooled features to a rotation on the training instances:

- ``--target canonical`` (default): the copy of the ground truth the symmetry head regresses
  (``canonical_symmetric_target`` over the shape symmetries); ``plain``: the ground truth.
- ``--probe head``: the network's own head structure (``ClassHead`` at the checkpoint's
  ``head_widths``, per-class outputs); ``mlp``: a 256-256 MLP with the class one-hot.
- ``--loss add``: the rotation part of ADD over the object's model points; ``l2``: L2 on the
  6D form. ``--steps``/``--batch``: the probe's budget (the main job trains about 1250 steps of
  32 instances).

It reports the validation medians of the shape-symmetry-aware rotation error per family, the
probe's beside the network's own. A probe far better than the network means the features hold
the rotation and the heads' training fails to read it; a probe near chance means the features
do not hold it. ``--cov`` adds a probe from the observed points' covariance alone (what
principal axes give); ``--raw`` feeds the probe the features unstandardised, as the network's
heads get them (is the input's scale what the heads lack?). ``--copy`` probes the symmetry head's classifier instead: a classifier of
the same structure trained on its frozen input (the pooled colour and point features) for the
canonical copy, its accuracy per family beside the network's (is the print in the features?).

    python tools/probe_rotation_features.py <run>/checkpoints/last.ckpt [--probe head --loss add]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from dttd.checkpoint import load_module, load_run_config


def collect(module, loader, limit: int) -> dict[str, torch.Tensor]:
    """Pooled head inputs, point covariances, rotations and classes of up to ``limit`` instances."""
    keys = ("feat", "cov", "R", "R_net", "obj", "copy_in", "copy_logits")
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    model_points: dict[int, torch.Tensor] = {}
    captured = {}
    hooks = [module.net.heads.register_forward_pre_hook(lambda m, a: captured.update(x=a[0]))]
    sym_head = getattr(module.net, "symmetry_head", None)
    if sym_head is not None:
        hooks.append(sym_head.register_forward_pre_hook(lambda m, a: captured.update(c=a[0])))
    iu = torch.triu_indices(3, 3)
    n = 0
    with torch.no_grad():
        for batch in loader:
            out = module(batch)
            x = captured["x"].float()  # (B, N, F)
            rows["feat"].append(torch.cat([x.mean(1), x.amax(1)], dim=-1))
            p = batch["points"].float()
            p = p - p.median(dim=1, keepdim=True).values
            cov = p.transpose(1, 2) @ p / p.shape[1]  # (B, 3, 3), m^2
            size = cov.diagonal(dim1=1, dim2=2).sum(-1, keepdim=True)
            shape = (cov / size[..., None])[:, iu[0], iu[1]]
            rows["cov"].append(torch.cat([shape, 10 * size.sqrt()], dim=-1))
            rows["R"].append(batch["R"].float())
            rows["R_net"].append(module.net.select_pose(out)[0].float())
            rows["obj"].append(batch["obj_id"])
            if "c" in captured and "sym_logits" in out:
                rows["copy_in"].append(captured["c"].float().flatten(1))
                rows["copy_logits"].append(out["sym_logits"].float())
            for o, m in zip(batch["obj_id"].tolist(), batch["model_points"].float()):
                model_points.setdefault(o, m)
            n += len(batch["obj_id"])
            if n >= limit:
                break
    for hook in hooks:
        hook.remove()
    data = {k: torch.cat(v) for k, v in rows.items() if v}
    data["model_points"] = torch.stack([model_points[o] for o in data["obj"].tolist()])
    return data


def fit_probe(train, val, key, target, args, num_classes, head_widths):
    """Train the probe on ``train[key]`` -> ``target`` (B, 3, 3); rotations for ``val``."""
    from dttd.models.heads import ClassHead, rotation_from_6d

    X, Xv = train[key], val[key]
    if not args.raw:
        mu, sd = X.mean(0), X.std(0) + 1e-6
        X, Xv = (X - mu) / sd, (Xv - mu) / sd
    torch.manual_seed(0)
    if args.probe == "head":
        head = ClassHead(X.shape[1], num_classes, 6, head_widths)
        with torch.no_grad():  # start at the identity, as the network's 6D head does
            head.out.bias.view(num_classes, 6).copy_(torch.tensor([1.0, 0, 0, 0, 1, 0]))

        def probe(x, obj):
            return head(x[:, None], obj)[:, 0]

        params = list(head.parameters())
    else:
        mlp = torch.nn.Sequential(
            torch.nn.Linear(X.shape[1] + num_classes, 256), torch.nn.ReLU(),
            torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, 6),
        )  # fmt: skip

        def probe(x, obj):
            return mlp(torch.cat([x, torch.nn.functional.one_hot(obj, num_classes).float()], 1))

        params = list(mlp.parameters())
    opt = torch.optim.Adam(params, 1e-3)
    y6 = target[..., :2].transpose(-1, -2).reshape(len(X), 6)
    for _ in range(args.steps):
        i = torch.randint(0, len(X), (args.batch,))
        out = probe(X[i], train["obj"][i])
        if args.loss == "l2":
            loss = (out - y6[i]).square().mean()
        else:
            pts = train["model_points"][i]
            diff = pts @ (rotation_from_6d(out) - target[i]).transpose(1, 2)
            loss = diff.norm(dim=-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return rotation_from_6d(probe(Xv, val["obj"]))


def fit_copy_probe(train, val, y, args, valid, head_widths) -> torch.Tensor:
    """A classifier of the symmetry head's structure on its frozen input -> predicted copies."""
    from dttd.models.heads import ClassHead

    X, Xv = train["copy_in"], val["copy_in"]
    mu, sd = X.mean(0), X.std(0) + 1e-6
    X, Xv = (X - mu) / sd, (Xv - mu) / sd
    torch.manual_seed(0)
    head = ClassHead(X.shape[1], valid.shape[0], valid.shape[1], head_widths)
    opt = torch.optim.Adam(head.parameters(), 1e-3)
    for _ in range(args.steps):
        i = torch.randint(0, len(X), (args.batch,))
        obj = train["obj"][i]
        logits = head(X[i][:, None], obj)[:, 0].masked_fill(~valid[obj], -1e4)
        loss = torch.nn.functional.cross_entropy(logits, y[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        logits = head(Xv[:, None], val["obj"])[:, 0].masked_fill(~valid[val["obj"]], -1e4)
    return logits.argmax(-1)


def main() -> None:
    from hydra.utils import instantiate

    from dttd.data.synthetic.objects import OBJECTS
    from dttd.metrics.functional import rotation_error_sym_deg
    from dttd.models.contract import full_model_config
    from dttd.models.losses import canonical_symmetric_target
    from dttd.symmetry import shape_symmetry_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--max-train", type=int, default=7000)
    ap.add_argument("--target", choices=("canonical", "plain"), default="canonical")
    ap.add_argument("--probe", choices=("head", "mlp"), default="head")
    ap.add_argument("--loss", choices=("add", "l2"), default="add")
    ap.add_argument("--steps", type=int, default=1250)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--cov", action="store_true", help="also probe from the point covariance")
    ap.add_argument("--copy", action="store_true", help="probe the copy classifier instead")
    ap.add_argument(
        "--raw",
        action="store_true",
        help="feed the probe the features as they are (default: standardised)",
    )
    args = ap.parse_args()
    cfg = load_run_config(args.ckpt)
    dm = instantiate(cfg.data, augment=False, num_workers=0, cache_crops="none", progress=False)
    dm.prepare_data()
    dm.setup("fit")
    module = load_module(args.ckpt)
    num_classes = dm.train_dataset.num_classes
    table, counts = shape_symmetry_table(dm.train_dataset.object_info, num_classes, 36)
    valid = torch.arange(table.shape[1])[None] < counts[:, None]
    train = collect(module, dm.train_dataloader(), args.max_train)
    val = collect(module, dm.val_dataloader(), 10**9)
    head_widths = full_model_config(cfg.model).get("head_widths", (640, 256, 128))
    family = [OBJECTS[o + 1].family if o + 1 in OBJECTS else "?" for o in val["obj"].tolist()]
    families = sorted(set(family))
    if args.copy:
        if "copy_in" not in train:
            raise SystemExit(f"{args.ckpt}: the network has no pooled copy classifier to probe")
        table, valid = module.net.symmetry_table, module.net.symmetry_valid  # the net's own copies
        labels = {}
        for name, data in (("train", train), ("val", val)):
            zeros = torch.zeros(len(data["R"]), 3)
            labels[name] = canonical_symmetric_target(
                data["R"], zeros, table[data["obj"]], valid[data["obj"]])[2]  # fmt: skip
        pred = {"network": val["copy_logits"].argmax(-1),
                "probe: frozen classifier input": fit_copy_probe(
                    train, val, labels["train"], args, valid, head_widths)}  # fmt: skip
        print(f"validation instances {len(val['obj'])}; copy accuracy, {args.steps} steps x "
              f"{args.batch}; majority = the most frequent copy of each family")  # fmt: skip
        print(f"{'':32s}{'all':>7s}" + "".join(f"{f:>8s}" for f in families))
        for name, p in pred.items():
            hit = (p == labels["val"]).float()
            cells = [hit[torch.tensor([f == g for g in family])].mean() for f in families]
            print(f"{name:32s}{hit.mean():7.2f}" + "".join(f"{c:8.2f}" for c in cells))
        return
    target = train["R"]
    if args.target == "canonical":
        zeros = torch.zeros(len(target), 3)
        target = canonical_symmetric_target(target, zeros, table[train["obj"]],
                                            valid[train["obj"]])[0]  # fmt: skip
    results = {"network": val["R_net"]}
    results["probe: pooled head input"] = fit_probe(train, val, "feat", target, args,
                                                    num_classes, head_widths)  # fmt: skip
    if args.cov:
        results["probe: point covariance"] = fit_probe(train, val, "cov", target, args,
                                                       num_classes, head_widths)  # fmt: skip
    print(f"validation instances {len(val['obj'])}; probe {args.probe}, loss {args.loss}, "
          f"target {args.target}, {args.steps} steps x {args.batch}")  # fmt: skip
    print("median shape-symmetry-aware rotation error (deg)")
    print(f"{'':28s}{'all':>7s}" + "".join(f"{f:>8s}" for f in families))
    sym = table[val["obj"]].double()
    for name, R in results.items():
        err = rotation_error_sym_deg(R.double(), val["R"].double(), sym)
        cells = [err[torch.tensor([f == g for g in family])].median() for f in families]
        print(f"{name:28s}{err.median():7.1f}" + "".join(f"{c:8.1f}" for c in cells))


if __name__ == "__main__":
    main()
