"""The transformers prefilter backend on a tiny randomly initialised LLaVA (CLIP vision tower + Llama
text model, byte-level tokenizer built offline) saved to a temp dir and loaded through the backend's own
loading code. Code path only: the answer is garbage, which must become a failed row with its raw text."""

from __future__ import annotations

import os

import numpy as np
import pytest
from runner_helpers import make_image_folder

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.driver import Driver
from manifests.parquet_io import read_latest
from stages.prefilter.prompt import PROMPT, InvalidAnswer
from stages.prefilter.stage import RAW_ANSWER_FILE, Config
from stages.prefilter.transformers_backend import ModelUnavailable, TransformersBackend

os.environ.setdefault("HF_HUB_OFFLINE", "1")
transformers = pytest.importorskip("transformers")

TEMPLATE = (
    "{% for m in messages %}{{ m['role'] }}: {% for c in m['content'] %}{% if c['type'] == 'text' %}{{ c['text'] }}"
    "{% else %}<image>{% endif %}{% endfor %}\n{% endfor %}{% if add_generation_prompt %}assistant: {% endif %}"
)


@pytest.fixture(scope="module")
def tiny_vlm(tmp_path_factory):
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers

    out = tmp_path_factory.mktemp("tiny_llava")
    specials = ["<pad>", "<s>", "</s>", "<image>"]
    tok = Tokenizer(
        models.BPE(vocab={c: i for i, c in enumerate(sorted(pre_tokenizers.ByteLevel.alphabet()))}, merges=[])
    )
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    tok.add_special_tokens(specials)
    fast = transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token="<s>",
        eos_token="</s>",
        pad_token="<pad>",
        extra_special_tokens={"image_token": "<image>"},
    )
    images = transformers.CLIPImageProcessorPil(size={"shortest_edge": 28}, crop_size={"height": 28, "width": 28})
    proc = transformers.LlavaProcessor(
        image_processor=images,
        tokenizer=fast,
        patch_size=14,
        vision_feature_select_strategy="default",
        chat_template=TEMPLATE,
        image_token="<image>",
        num_additional_image_tokens=1,
    )
    ids = {s: fast.convert_tokens_to_ids(s) for s in specials}
    cfg = transformers.LlavaConfig(
        vision_config=transformers.CLIPVisionConfig(
            hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, image_size=28, patch_size=14
        ),
        text_config=transformers.LlamaConfig(
            vocab_size=len(fast), hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
            num_key_value_heads=1, max_position_embeddings=8192, bos_token_id=ids["<s>"], eos_token_id=ids["</s>"],
            pad_token_id=ids["<pad>"],
        ),
        image_token_index=ids["<image>"],
        vision_feature_select_strategy="default",
        vision_feature_layer=-1,
    )  # fmt: skip
    transformers.set_seed(0)
    transformers.LlavaForConditionalGeneration(cfg).save_pretrained(out)
    proc.save_pretrained(out)
    return out


def test_loads_prompts_with_images_and_rejects_garbage(tiny_vlm, monkeypatch):
    backend = TransformersBackend.from_config(Config(backend="transformers", model=str(tiny_vlm), max_tokens=8))
    calls = []
    real = backend.model.generate

    def spy(**kw):
        calls.append(kw)
        return real(**kw)

    monkeypatch.setattr(backend.model, "generate", spy)
    frames = [np.random.default_rng(i).integers(0, 255, (60, 80, 3), dtype=np.uint8) for i in range(3)]
    with pytest.raises(InvalidAnswer) as info:
        backend.classify(frames)
    (kw,) = calls
    assert tuple(kw["pixel_values"].shape) == (3, 3, 28, 28)  # the three frames, as images
    ids = kw["input_ids"][0].tolist()
    image_id = backend.processor.tokenizer.convert_tokens_to_ids("<image>")
    assert ids.count(image_id) == 3 * (2 * 2)  # 4 patch tokens per 28x28 image ('default' drops CLS)
    text = backend.processor.tokenizer.decode([i for i in ids if i != image_id])
    assert PROMPT in text
    assert kw["max_new_tokens"] == 8 and kw["do_sample"] is False
    assert isinstance(info.value.raw, str) and len(info.value.raw) > 0


def test_missing_model_dir_is_a_clear_error(tmp_path):
    with pytest.raises(ModelUnavailable, match=r"prefilter\.model"):
        TransformersBackend.from_config(Config(backend="transformers", model=str(tmp_path / "nope")))


def test_stage_through_runner_gives_failed_row_with_raw_text(tiny_vlm, tmp_path):
    folder = make_image_folder(tmp_path / "clip", n=4)
    lst = tmp_path / "l.txt"
    lst.write_text(f"{folder}\n")
    cfg = {"backend": "transformers", "model": str(tiny_vlm), "n_frames": 2, "max_tokens": 8}
    pipeline = configured_pipeline(RunConfig(stages={"prefilter": cfg}))
    Driver(pipeline, select("ingest,prefilter", pipeline), tmp_path / "w", make_executor("local", 0)).run(
        parse_list(lst)
    )
    (row,) = read_latest(tmp_path / "w", "prefilter").to_pylist()
    assert row["status"] == "failed" and row["error_type"] == "InvalidAnswer"
    raw = (tmp_path / "w" / "clips" / row["clip_id"] / "logs" / RAW_ANSWER_FILE).read_text()
    assert len(raw) > 0 and "raw answer:" in row["error"]
