"""`wbvla rrg`: Relative Reconstruction Gain of LAMs (paper, Appendix C.5) and code-primitive agreement.

RRG = (MSE_base - MSE_recon) / MSE_base, where MSE_base copies o_t as the prediction of o_{t+k}; both are
means over deterministic evaluation pairs (``pairs_per_clip`` evenly spaced starts per clip, gap ``k``)
of held-out clips, per primitive, per domain and overall, in each LAM's own target space (pixels for
the patch backbone, DINOv2 features for dinov2). When clips carry primitives, the agreement between a
pair's code (the tuple of its latent tokens) and its clip's primitive: normalised mutual information
(arithmetic normalisation) and purity.

Run directory: ``table.md``, ``table.csv``, ``results.json``, ``rrg.png`` (bars per primitive),
``retrieval-<lam>.png`` (for the most used codes, frames that each code labels, from each source).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wbvla_cli.data import primitives as P
from wbvla_cli.data.store import ClipStore
from wbvla_cli.errors import ConfigError


@dataclass(frozen=True)
class RrgConfig:
    lams: tuple[str, ...] = ()
    data: tuple[str, ...] = ()
    split: str = "val"
    k_s: float | None = None
    pairs_per_clip: int = 8
    device: str = "cpu"

    def validate(self) -> None:
        if not self.lams:
            raise ConfigError("give at least one --lam RUN")
        if not self.data:
            raise ConfigError("give at least one --data STORE")
        if self.split not in ("val", "train", "all"):
            raise ConfigError("--split must be val, train or all")
        if self.pairs_per_clip < 1:
            raise ConfigError("--pairs-per-clip must be at least 1")
        if self.k_s is not None and self.k_s <= 0:
            raise ConfigError("--k must be positive")

    def named(self) -> list[tuple[str, str]]:
        out = []
        for spec in self.lams:
            name, _, path = spec.partition("=") if "=" in spec else ("", "", spec)
            out.append((name, path))
        return out


def _lam_name(meta: dict, path: str, used: set[str]) -> str:
    base = meta["kind"]
    name, i = base, 2
    while name in used:
        name, i = f"{base}-{i}", i + 1
    return name


def check(cfg: RrgConfig) -> list[dict[str, Any]]:
    """Refuse LAMs and stores that cannot be evaluated together; the parents' manifest entries."""
    from wbvla_cli.data.store import store_input
    from wbvla_cli.lam.train import load_lam

    sizes = set()
    inputs = []
    for _, path in cfg.named():
        _, _, meta, info = load_lam(path)
        sizes.add(meta["image_size"])
        inputs.append(info.as_input())
    inputs += [store_input(d) for d in cfg.data]
    for d in cfg.data:
        with ClipStore(d) as s:
            for size in sizes:
                if (s.height, s.width) != (size, size):
                    raise ConfigError(
                        f"store {s.path} holds {s.width}x{s.height} frames; a LAM was trained on {size}x{size}"
                    )
            if not _clip_ids(s, cfg.split):
                raise ConfigError(
                    f"store {s.path} has no clips in split '{cfg.split}' (--split all evaluates every clip)"
                )
    return inputs


def _clip_ids(store: ClipStore, split: str) -> list[int]:
    return store.select(split=None if split == "all" else split)


def nmi(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised mutual information with arithmetic-mean normalisation (0 when either is constant)."""
    _, ai = np.unique(a, return_inverse=True, axis=0) if a.ndim > 1 else np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    ai, bi = ai.ravel(), bi.ravel()
    n = len(ai)
    if n == 0:
        return 0.0
    joint = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(joint, (ai, bi), 1)
    p = joint / n
    pa, pb = p.sum(1), p.sum(0)
    nz = p > 0
    mi = float((p[nz] * np.log(p[nz] / (pa[:, None] * pb[None, :])[nz])).sum())
    ha = float(-(pa[pa > 0] * np.log(pa[pa > 0])).sum())
    hb = float(-(pb[pb > 0] * np.log(pb[pb > 0])).sum())
    return 0.0 if ha + hb == 0 else 2 * mi / (ha + hb)


def purity(codes: np.ndarray, labels: np.ndarray) -> float:
    _, ci = (
        np.unique(codes, return_inverse=True, axis=0)
        if codes.ndim > 1
        else np.unique(codes, return_inverse=True)
    )
    ci = ci.ravel()
    total = 0
    for c in np.unique(ci):
        _, counts = np.unique(labels[ci == c], return_counts=True)
        total += counts.max()
    return total / max(len(labels), 1)


def run_rrg(run, cfg: RrgConfig, ui) -> dict[str, Any]:
    from wbvla_cli.lam.data import eval_pairs
    from wbvla_cli.lam.train import evaluate, load_lam, rrg

    stores = [ClipStore(d) for d in cfg.data]
    results: dict[str, Any] = {}
    used: set[str] = set()
    per_pair_store: dict[str, Any] = {}
    with ui.progress("rrg", len(cfg.lams)) as advance:
        for name, path in cfg.named():
            backbone, model, meta, info = load_lam(path, device=cfg.device)
            name = name or _lam_name(meta, path, used)
            used.add(name)
            k = cfg.k_s if cfg.k_s is not None else 0.5 * sum(meta["k_seconds"])
            pairs, prims, domains, sources = [], [], [], []
            for si, s in enumerate(stores):
                for c, t, kk in eval_pairs(s, _clip_ids(s, cfg.split), k, cfg.pairs_per_clip):
                    pairs.append((si, c, t, kk))
                    clip = s.clips[c]
                    prims.append(clip.primitive)
                    domains.append(clip.domain)
                    sources.append(f"{clip.domain} / {clip.source_kind}")
            ev = evaluate(backbone, model, stores, pairs, cfg.device)
            prims_a, dom_a = np.array(prims), np.array(domains)
            per_prim = {}
            for p in [q for q in P.PRIMITIVES if q in set(prims)] + sorted(set(prims) - set(P.PRIMITIVES)):
                m = prims_a == p
                per_prim[p] = rrg(ev["base"][m], ev["recon"][m])
            per_domain = {
                d: rrg(ev["base"][dom_a == d], ev["recon"][dom_a == d])
                for d in ("loco", "mani")
                if (dom_a == d).any()
            }
            codes = ev["codes"]
            labelled = prims_a != P.MANIPULATE
            if labelled.sum() > 1 and len(set(prims_a[labelled])) > 1:
                nmi_v = nmi(codes[labelled], prims_a[labelled])
                pur = purity(codes[labelled], prims_a[labelled])
                nmi_tok = [nmi(codes[labelled, j], prims_a[labelled]) for j in range(codes.shape[1])]
            else:
                nmi_v, pur, nmi_tok = float("nan"), float("nan"), []
            usage = len(np.unique(codes)) / model.arch.codebook_size if len(codes) else 0.0
            results[name] = {
                "run": str(info.path),
                "kind": meta["kind"],
                "backbone": meta["backbone"],
                "k_s": k,
                "pairs": len(pairs),
                "overall": rrg(ev["base"], ev["recon"]),
                "per_domain": per_domain,
                "per_primitive": per_prim,
                "nmi": nmi_v,
                "nmi_per_token": nmi_tok,
                "purity": pur,
                "code_usage": usage,
                "distinct_codes": int(len(np.unique(codes, axis=0))) if len(codes) else 0,
            }
            per_pair_store[name] = (pairs, codes, np.array(sources))
            advance(1)
    table = _tables(run, results)
    _bars(run, results)
    for name, (pairs, codes, sources) in per_pair_store.items():
        _retrieval(run, name, stores, pairs, codes, sources)
    run.write_json("results.json", results)
    for s in stores:
        s.close()
    slim = {
        n: {
            "overall": r["overall"],
            "per_primitive": r["per_primitive"],
            "nmi": r["nmi"],
            "code_usage": r["code_usage"],
            "purity": r["purity"],
            "per_domain": r["per_domain"],
        }
        for n, r in results.items()
    }
    return {"lams": slim, "table": table}


def _tables(run, results: dict[str, Any]):
    from rich.table import Table

    prims = []
    for r in results.values():
        prims += [p for p in r["per_primitive"] if p not in prims]
    cols = prims + ["loco", "mani", "overall", "NMI", "purity"]
    md = ["| LAM | " + " | ".join(cols) + " |", "| --- |" + " --- |" * len(cols)]
    csv = ["lam," + ",".join(cols)]
    t = Table(title="RRG (%) per primitive, per domain, overall; code-primitive NMI and purity")
    t.add_column("LAM")
    for col in cols:
        t.add_column(col, justify="right")

    def f(x, pct=True):
        if x is None or (isinstance(x, float) and np.isnan(x)):
            return "-"
        return f"{100 * x:.1f}" if pct else f"{x:.2f}"

    for n, r in results.items():
        vals = [f(r["per_primitive"].get(p)) for p in prims]
        vals += [
            f(r["per_domain"].get("loco")),
            f(r["per_domain"].get("mani")),
            f(r["overall"]),
            f(r["nmi"], False),
            f(r["purity"], False),
        ]
        md.append(f"| {n} | " + " | ".join(vals) + " |")
        csv.append(n + "," + ",".join(vals))
        t.add_row(n, *vals)
    with run.artifact("table.md") as tmp:
        tmp.write_text("\n".join(md) + "\n")
    with run.artifact("table.csv") as tmp:
        tmp.write_text("\n".join(csv) + "\n")
    return t


def _bars(run, results: dict[str, Any]) -> None:
    from wbvla_cli.plotting import _plt

    plt = _plt()
    groups = []
    for r in results.values():
        groups += [p for p in r["per_primitive"] if p not in groups]
    groups += ["overall"]
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(groups) * max(1, len(results)) / 2 + 3), 3.8))
    w = 0.8 / max(len(results), 1)
    x = np.arange(len(groups))
    for i, (n, r) in enumerate(results.items()):
        vals = [r["per_primitive"].get(g, np.nan) if g != "overall" else r["overall"] for g in groups]
        ax.bar(x + i * w - 0.4 + w / 2, 100 * np.array(vals, dtype=float), w, label=n)
    ax.set_xticks(x, groups, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("RRG (%)")
    ax.axhline(0, color="k", lw=0.8)
    ax.legend(fontsize=8)
    ax.set_title("Relative Reconstruction Gain over the copy-last-frame baseline")
    fig.tight_layout()
    with run.artifact("rrg.png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _retrieval(run, name, stores, pairs, codes, sources, top: int = 6, per_source: int = 4) -> None:
    """Rows: the most used codes; columns: o_t of pairs with that code, one per clip, from each domain and source."""
    import cv2

    if len(codes) == 0:
        return
    tuples, inv, counts = np.unique(codes, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.argsort(-counts)[:top]
    kinds = sorted(set(sources.tolist()))
    h, w = stores[0].height, stores[0].width
    label_w = 150
    cols = per_source * len(kinds)
    sheet = np.full((len(order) * (h + 4) + 18, label_w + cols * w + 8 * (len(kinds) - 1), 3), 255, np.uint8)
    for j, kind in enumerate(kinds):
        cv2.putText(
            sheet,
            kind,
            (label_w + j * (per_source * w + 8) + 4, 13),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    for r, ti in enumerate(order):
        y = 18 + r * (h + 4)
        code = "-".join(str(int(x)) for x in tuples[ti])
        cv2.putText(
            sheet, f"code {code}", (4, y + h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 1, cv2.LINE_AA
        )
        cv2.putText(
            sheet,
            f"n={counts[ti]}",
            (4, y + h // 2 + 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.36,
            (80, 80, 80),
            1,
            cv2.LINE_AA,
        )
        for j, kind in enumerate(kinds):
            idx, seen = [], set()
            for i in np.nonzero(inv == ti)[0]:  # one frame per clip, so that a row shows several clips
                key = (pairs[i][0], pairs[i][1])
                if sources[i] == kind and key not in seen:
                    seen.add(key)
                    idx.append(i)
                if len(idx) == per_source:
                    break
            for m, i in enumerate(idx):
                si, c, t, _k = pairs[i]
                x0 = label_w + j * (per_source * w + 8) + m * w
                sheet[y : y + h, x0 : x0 + w] = stores[si].frame(c, t)
    with run.artifact(f"retrieval-{name}.png") as tmp:
        ok, buf = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        tmp.write_bytes(buf.tobytes())
