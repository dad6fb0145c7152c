#!/usr/bin/env python3
"""Export an official Dust3R checkpoint to the ONNX signatures Huginn loads.

Not run in CI (it needs PyTorch, the Dust3R sources and a checkpoint download). On a machine
with them:

    git clone --recursive https://github.com/naver/dust3r && pip install -r dust3r/requirements.txt
    pip install onnx
    python3 tools/export_dust3r_onnx.py --dust3r ./dust3r \
        --checkpoint naver/DUSt3R_ViTLarge_BaseDecoder_512_dpt --width 512 --height 384 \
        --out models/dust3r_512x384 [--split] [--opset 17]

Writes `OUT.onnx` (single graph: img1, img2 [N,3,H,W] float32, true_shape1, true_shape2
[N,2] int64 → pts3d1 [N,H,W,3], conf1 [N,H,W], pts3d2 [N,H,W,3], conf2 [N,H,W]), or with
--split `OUT_encoder.onnx` (imgs [N,3,H,W] → feats) and `OUT_decoder.onnx` (feat1, feat2 →
the same four outputs). The resolution is fixed at export (sides multiples of 16; Dust3R's
512 models were trained 512 wide, and Huginn feeds square views as 512×384 by default).
Then: `huginn pair a.png b.png --fov 90 --model dust3r:OUT.onnx` (or
`dust3r:OUT_encoder.onnx,OUT_decoder.onnx`).
"""
import argparse
import sys

import torch


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dust3r", required=True, help="path to a clone of naver/dust3r")
    ap.add_argument("--checkpoint", required=True, help="a .pth file or a Hugging Face model name")
    ap.add_argument("--width", type=int, default=512)
    ap.add_argument("--height", type=int, default=384)
    ap.add_argument("--out", required=True, help="output path without .onnx")
    ap.add_argument("--split", action="store_true", help="export encoder and decoder separately")
    ap.add_argument("--opset", type=int, default=17)
    args = ap.parse_args()
    if args.width % 16 or args.height % 16:
        sys.exit(f"--width {args.width} and --height {args.height} must be multiples of 16")

    sys.path.insert(0, args.dust3r)
    from dust3r.model import AsymmetricCroCo3DStereo  # noqa: E402 (needs the path above)

    model = AsymmetricCroCo3DStereo.from_pretrained(args.checkpoint).eval()
    H, W = args.height, args.width
    shape = torch.tensor([[H, W]], dtype=torch.int64)
    dummy = torch.zeros(1, 3, H, W)
    batch = {0: "N"}

    def heads(dec1, dec2, n):
        shape_n = shape.expand(n, 2)
        res1 = model._downstream_head(1, [tok.float() for tok in dec1], shape_n)
        res2 = model._downstream_head(2, [tok.float() for tok in dec2], shape_n)
        return res1["pts3d"], res1["conf"], res2["pts3d"], res2["conf"]

    outputs = ["pts3d1", "conf1", "pts3d2", "conf2"]
    axes = {name: batch for name in outputs}

    if not args.split:

        class Single(torch.nn.Module):
            def forward(self, img1, img2, true_shape1, true_shape2):
                f1, f2, pos1, pos2 = model._encode_image_pairs(img1, img2, true_shape1, true_shape2)
                dec1, dec2 = model._decoder(f1, pos1, f2, pos2)
                return heads(dec1, dec2, img1.shape[0])

        torch.onnx.export(
            Single(), (dummy, dummy, shape, shape), f"{args.out}.onnx", opset_version=args.opset,
            input_names=["img1", "img2", "true_shape1", "true_shape2"], output_names=outputs,
            dynamic_axes={"img1": batch, "img2": batch, "true_shape1": batch, "true_shape2": batch, **axes})
        print(f"wrote {args.out}.onnx")
        return

    # The decoder needs the patch positions, which depend only on the (fixed) resolution.
    _, positions, _ = model._encode_image(dummy, shape)

    class Encoder(torch.nn.Module):
        def forward(self, imgs):
            feats, _, _ = model._encode_image(imgs, shape.expand(imgs.shape[0], 2))
            return feats

    class Decoder(torch.nn.Module):
        def forward(self, feat1, feat2):
            n = feat1.shape[0]
            pos = positions.expand(n, *positions.shape[1:])
            dec1, dec2 = model._decoder(feat1, pos, feat2, pos)
            return heads(dec1, dec2, n)

    torch.onnx.export(Encoder(), (dummy,), f"{args.out}_encoder.onnx", opset_version=args.opset,
                      input_names=["imgs"], output_names=["feats"], dynamic_axes={"imgs": batch, "feats": batch})
    with torch.no_grad():
        feats = Encoder()(dummy)
    torch.onnx.export(Decoder(), (feats, feats), f"{args.out}_decoder.onnx", opset_version=args.opset,
                      input_names=["feat1", "feat2"], output_names=outputs,
                      dynamic_axes={"feat1": batch, "feat2": batch, **axes})
    print(f"wrote {args.out}_encoder.onnx and {args.out}_decoder.onnx")


if __name__ == "__main__":
    main()
