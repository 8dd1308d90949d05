"""Writes tests/fixtures/clip_preprocess/: frames and what Hugging Face's CLIP image processor makes of them,
the reference tests/clip.rs matches `etclip::clip::image::resize_crop` and `etclip::clip::pixels` against.

Needs transformers, pillow and numpy (no torch; downloads nothing); the frames are drawn by this checkout's stub
renderer (sim_bridge.render, numpy only):

    pip install transformers pillow numpy
    python tools/clip_preprocess_fixture.py [--out tests/fixtures/clip_preprocess]

The processor is transformers' PIL backend, `CLIPImageProcessorPil()` (transformers 5; 4.x's `CLIPImageProcessor`):
what 5's `CLIPImageProcessor()` falls back to without torchvision, and the one that resizes as OpenAI's CLIP
preprocessing does (torchvision's Resize on a PIL image is PIL's resize); with torchvision installed, 5's
`CLIPImageProcessor()` resizes with torch instead. Its class defaults are openai/clip-vit-base-patch32's
preprocessor_config.json (OPENAI below; checked by building it from that config too): shortest edge to 224 with PIL's
bicubic filter, centre crop 224 x 224, x 1/255, OpenAI's mean / std. Transformers 4.57.6 and 5.27.1 write the same
files.

Written there, per case NAME:
  NAME.png       the input frame (RGB)
  NAME_hf.png    HF's resized and cropped image (224 x 224 RGB), the uint8 image its floats are made from
  hf.json        per case: the input size, HF's float pixel_values at SAMPLES flat (C, H, W) indices, and
                 the largest difference between all of HF's floats and (NAME_hf / 255 - mean) / std
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import PIL
import transformers
from PIL import Image

PilProcessor = getattr(transformers, "CLIPImageProcessorPil", None) or transformers.CLIPImageProcessor

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from sim_bridge.bench import synthetic_kitchen  # noqa: E402
from sim_bridge.render import Renderer, RenderView  # noqa: E402

# openai/clip-vit-base-patch32's preprocessor_config.json
OPENAI = {"crop_size": 224, "do_center_crop": True, "do_normalize": True, "do_resize": True,
          "image_mean": [0.48145466, 0.4578275, 0.40821073], "image_std": [0.26862954, 0.26130258, 0.27577711],
          "resample": 3, "size": 224}
EYE = 1.576  # THOR's camera height
SAMPLES = 64


def kitchen(width, height):
    boxes, seeds, static, room, _ = synthetic_kitchen(0)
    view = RenderView(boxes, seeds, static, room, 1, (0.5, EYE, 0.5, 0.0, 30.0))
    return Renderer(width, height, backend="numpy").render(view, instance=False, depth=False).rgb


def edges(width, height):
    """Hard 0/255 edges (the bicubic filter overshoots and clips), one-pixel stripes and noise: an upscale."""
    y, x = np.mgrid[0:height, 0:width]
    rgb = np.stack([(x // 7 + y // 5) % 2 * 255, (x % 2) * 255, (x * 255) // (width - 1)], -1)
    rgb[height // 3: height // 3 + 16] = np.random.default_rng(0).integers(0, 256, (16, width, 3))
    return rgb.astype(np.uint8)


CASES = {"kitchen_300x300": lambda: kitchen(300, 300), "kitchen_320x240": lambda: kitchen(320, 240),
         "edges_160x200": lambda: edges(160, 200)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "tests/fixtures/clip_preprocess"))
    out = Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)
    processor = PilProcessor()
    mean, std = (np.array(v, np.float32)[:, None, None] for v in (OPENAI["image_mean"], OPENAI["image_std"]))
    cases = {}
    for name, make in CASES.items():
        rgb = make()
        image = Image.fromarray(rgb, "RGB")
        image.save(out / f"{name}.png", optimize=True)
        want = processor(Image.open(out / f"{name}.png"), return_tensors="np")["pixel_values"][0]
        again = PilProcessor(**OPENAI)(image, return_tensors="np")["pixel_values"][0]
        assert want.shape == (3, 224, 224) and want.dtype == np.float32 and np.array_equal(want, again)
        # the floats are an affine map of a uint8 image: store that image, check the map is exact
        u8 = np.rint((want * std + mean) * 255).astype(np.uint8)
        rebuilt = (u8.astype(np.float32) / 255 - mean) / std
        gap = float(np.abs(rebuilt - want).max())
        assert gap < 1e-6, gap
        Image.fromarray(u8.transpose(1, 2, 0), "RGB").save(out / f"{name}_hf.png", optimize=True)
        idx = np.linspace(0, want.size - 1, SAMPLES).round().astype(int)
        cases[name] = {"width": image.width, "height": image.height, "indices": idx.tolist(),
                       "values": [float(v) for v in want.ravel()[idx]], "rebuild_max_diff": gap}
        print(f"{name}: {image.width}x{image.height}, rebuilt from uint8 within {gap:.1e}")
    meta = {"transformers": transformers.__version__, "pillow": PIL.__version__,
            "processor": type(processor).__name__, "cases": cases}
    (out / "hf.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
