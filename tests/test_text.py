"""Text encoders: the offline MiniLM and the CLIP path (a tiny registered open_clip model,
random weights saved to a file and loaded back)."""

import json

import numpy as np
import pytest
import torch

from pdp.policy.text import ClipEncoder, MiniLMEncoder, check_encoder, text_encoder

TINY = {"embed_dim": 32,
        "vision_cfg": {"image_size": 32, "layers": 1, "width": 32, "patch_size": 16, "head_width": 16},
        "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 1}}


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    import open_clip

    folder = tmp_path_factory.mktemp("clipcfg")
    (folder / "pdp-tiny-clip.json").write_text(json.dumps(TINY))
    open_clip.add_model_config(folder)
    torch.manual_seed(0)
    enc = ClipEncoder(model="pdp-tiny-clip")
    weights = folder / "tiny.pt"
    torch.save(enc.model.state_dict(), weights)
    return enc, weights


def test_clip_weights_from_a_file(tiny_clip):
    enc, weights = tiny_clip
    loaded = text_encoder(f"clip/pdp-tiny-clip:{weights}")
    assert loaded.dim == 32 and loaded.name == "clip:pdp-tiny-clip"
    a = enc.encode(["a person dances", "a person walks"])
    b = loaded.encode(["a person dances", "a person walks"])
    assert np.allclose(a, b, atol=1e-5)  # the same weights give the same embeddings
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5) and not np.allclose(a[0], a[1])


def test_minilm_embeds_offline_and_caches():
    enc = MiniLMEncoder()
    x = enc.encode(["a person dances", "someone is dancing", "a person does a backflip"])
    assert x.shape == (3, 384)
    assert x[0] @ x[1] > x[0] @ x[2]  # a paraphrase is closer than another motion
    assert "a person dances" in enc._cache


def test_an_encoder_mismatch_is_a_clear_error(tiny_clip):
    enc, _ = tiny_clip
    check_encoder({"name": enc.name, "dim": enc.dim}, enc, "x.pt")
    with pytest.raises(ValueError, match="x.pt: trained with text encoder minilm"):
        check_encoder({"name": "minilm", "dim": 384, "spec": "minilm"}, enc, "x.pt")
    with pytest.raises(ValueError, match="unknown text encoder"):
        text_encoder("word2vec")
