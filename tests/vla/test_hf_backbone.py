"""--backbone hf: a tiny random PaliGemma built here from a config and saved (no download), trained through
pretrain-vla with the latent codes added to its vocabulary; other directories refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import assert_one_line_error, run_cli, run_cli_here

WORDS = ("what action should the robot take to walk forward backward turn left right toward pick up place "
         "the a cup box basket cart green red blue into on of and move reach grasp").split()  # fmt: skip


def build_tiny_paligemma(path: Path) -> Path:
    """A PaliGemma of 32x32 images, one vision and one language layer, a word-level tokenizer; saved."""
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, trainers
    from transformers import (
        GemmaConfig,
        PaliGemmaConfig,
        PaliGemmaForConditionalGeneration,
        PaliGemmaProcessor,
        PreTrainedTokenizerFast,  # fmt: skip
        SiglipImageProcessorPil,
        SiglipVisionConfig,
    )

    tok = Tokenizer(models.WordLevel(unk_token="<unk>"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.train_from_iterator([" ".join(WORDS)], trainers.WordLevelTrainer(special_tokens=["<pad>", "<eos>",
                                                                                        "<bos>", "<unk>"]))  # fmt: skip
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="<eos>", bos_token="<bos>",
                                   unk_token="<unk>")  # fmt: skip
    proc = PaliGemmaProcessor(image_processor=SiglipImageProcessorPil(size={"height": 32, "width": 32},
                                                                      image_seq_length=16), tokenizer=fast)  # fmt: skip
    vision = SiglipVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                                image_size=32, patch_size=8)  # fmt: skip
    text = GemmaConfig(vocab_size=len(proc.tokenizer), hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                       num_attention_heads=2, num_key_value_heads=1, head_dim=16)  # fmt: skip
    cfg = PaliGemmaConfig(vision_config=vision, text_config=text, image_token_index=proc.image_token_id,
                          projection_dim=32)  # fmt: skip
    PaliGemmaForConditionalGeneration(cfg).save_pretrained(str(path))
    proc.save_pretrained(str(path))
    return path


@pytest.fixture(scope="module")
def tiny_vlm(tmp_path_factory) -> Path:
    return build_tiny_paligemma(tmp_path_factory.mktemp("hf") / "tiny-paligemma")


def test_hf_backbone_learns_code_tokens_and_reloads(tiny_vlm, lams, loco_store, mani_store, tmp_path):
    root = tmp_path / "runs"
    p = run_cli_here("pretrain-vla", "--backbone", "hf", "--backbone-path", str(tiny_vlm),
                     "--lam-loco", lams["loco"], "--lam-mani", lams["mani"], "--data", str(loco_store),
                     str(mani_store), "--steps", "6", "--batch-size", "4", "--val-every", "3", "--threads", "1",
                     "--runs-root", str(root), "--json", "--quiet")  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    run = Path(out["run_dir"])
    assert out["steps"] == 6
    for h in ("mani", "loco"):
        r = out["heads"][h]
        assert 0 <= r["top1"] <= r["top3"] <= 1 and r["language_only"] is not None
    meta = json.loads((run / "vla.json").read_text())
    assert meta["backbone"] == "hf" and meta["family"] == "paligemma" and meta["decoding"] == "autoregressive"
    assert (run / "hf" / "config.json").is_file() and not (run / "tokenizer.json").exists()
    assert any((run / "checkpoints").glob("*.safetensors"))  # tied embeddings are saved one copy per name
    inputs = json.loads((run / "manifest.json").read_text())["inputs"]
    assert any(i.get("role") == "backbone" and i.get("model_type") == "paligemma" for i in inputs)
    # the vocabulary grew by one token per code of each head, and the saved model reloads with them
    import torch

    from wbvla_cli.vla.train import load_vla

    base_vocab = json.loads((tiny_vlm / "config.json").read_text())["text_config"]["vocab_size"]
    saved = json.loads((run / "hf" / "config.json").read_text())["text_config"]["vocab_size"]
    n_codes = sum(meta["heads"][h]["codebook"] for h in ("mani", "loco"))
    assert saved == base_vocab + n_codes
    model, encode, _ = load_vla(run)
    tok = model.processor.tokenizer
    assert tok.convert_tokens_to_ids("<MANI_0>") != tok.unk_token_id
    ids = torch.from_numpy(encode(["walk forward", "pick up the cup"]))
    logits = model.predict(torch.zeros(2, 64, 64, 3, dtype=torch.uint8), ids)
    assert logits["mani"].shape == (2, meta["heads"]["mani"]["positions"], meta["heads"]["mani"]["codebook"])
    assert logits["loco"].shape == (2, meta["heads"]["loco"]["positions"], meta["heads"]["loco"]["codebook"])
    # teacher forcing scores the same positions greedy decoding fills: its own greedy codes reproduce them
    greedy = {h: v.argmax(-1) for h, v in logits.items()}
    forced = model(torch.zeros(2, 64, 64, 3, dtype=torch.uint8), ids, greedy)
    for h in greedy:
        assert torch.allclose(forced[h], logits[h], atol=1e-4)


def test_hf_backbone_is_trained_not_frozen(tiny_vlm, lams, loco_store, mani_store):
    """One optimiser step on teacher-forced codes lowers their cross-entropy (the code tokens are learnable)."""
    import torch

    from wbvla_cli.vla.hf import HfVLA
    from wbvla_cli.vla.model import ce_loss

    torch.manual_seed(0)
    m = HfVLA(tiny_vlm, (("mani", 2, 8), ("loco", 2, 8)), 64)
    ids = torch.from_numpy(m.prompter(["walk forward", "turn left toward the cart"]))
    images = torch.from_numpy(np.random.default_rng(0).integers(0, 255, (2, 64, 64, 3), dtype=np.uint8))
    codes = {"mani": torch.tensor([[1, 2], [3, 4]]), "loco": torch.tensor([[5, 6], [7, 0]])}
    opt = torch.optim.Adam(m.parameters(), lr=1e-2)
    before = float(ce_loss(m(images, ids, codes), codes).detach())
    for _ in range(5):
        opt.zero_grad()
        ce_loss(m(images, ids, codes), codes).backward()
        opt.step()
    assert float(ce_loss(m(images, ids, codes), codes).detach()) < before - 0.5


def test_hf_backbone_refuses_other_directories(lams, loco_store, tmp_path):
    bert = tmp_path / "bert"
    bert.mkdir()
    (bert / "config.json").write_text(json.dumps({"model_type": "bert", "hidden_size": 8}))
    empty = tmp_path / "empty"
    empty.mkdir()
    base = ["pretrain-vla", "--lam-mani", lams["mani"], "--data", str(loco_store), "--runs-root",
            str(tmp_path / "runs"), "--backbone", "hf"]  # fmt: skip
    for path, fragment in ((bert, "not a vision-language model"), (empty, "no config.json"),
                           (tmp_path / "missing", "no such directory")):  # fmt: skip
        p = run_cli_here(*base, "--backbone-path", str(path))
        assert_one_line_error(p, fragment)
    assert_one_line_error(run_cli(*base), "--backbone-path")  # one through a fresh interpreter
    assert not (tmp_path / "runs").exists()
