"""Export of a trained detector: ONNX (run through cv2.dnn by `proposals.dnn`) and its model card."""

from __future__ import annotations

from pathlib import Path

from proposals.training.config import PAD_VALUE, DetConfig
from proposals.training.network import export_module


def export_onnx(net, cfg: DetConfig, path: Path) -> None:
    """Export to ONNX (legacy TorchScript exporter: needs no onnxscript), fixed input (1,3,h,w)."""
    import torch

    w, h = cfg.input_size
    torch.onnx.export(
        export_module(net),
        (torch.zeros(1, 3, h, w),),
        str(path),
        dynamo=False,
        input_names=["images"],
        output_names=["output"],
        opset_version=17,
    )


def write_card(path: Path, model_file: str, cfg: DetConfig, score_threshold: float, provenance: dict) -> None:
    import yaml

    card = {
        "name": "frustal_det",
        "model": model_file,
        "decoder": "frustal_dense",
        "input_size": list(cfg.input_size),
        "resize": "letterbox",
        "pad_value": PAD_VALUE,
        "scale": 1.0 / 255.0,
        "mean": [0.0, 0.0, 0.0],
        "swap_rb": True,
        "classes": list(cfg.classes),
        "class_map": {c: c for c in cfg.classes},
        "score_threshold": float(score_threshold),
        "nms_threshold": 0.7,  # the dense decoder's boxes: see proposals/models/README.md
        "max_detections": 100,
        "provenance": provenance,
    }
    path.write_text(yaml.safe_dump(card, sort_keys=False, width=100))


def export_trained(model_pt: Path, out: Path, score_threshold: float) -> Path:
    """Export a trained ``model.pt`` into `out`: ``frustal_det.onnx`` and its card ``frustal_det.yaml``,
    whose provenance lists the model's training stages. Returns the ONNX path."""
    import json
    import time
    from dataclasses import asdict

    import torch

    from proposals.training.network import load_trained

    net, cfg = load_trained(model_pt)
    onnx_path = out / "frustal_det.onnx"
    export_onnx(net, cfg, onnx_path)
    state = torch.load(model_pt, map_location="cpu", weights_only=False)
    provenance = {
        "how": "frustal train-proposer, once per stage below (each stage continues from the previous "
        "model.pt with --init); the synthetic datasets come from `frustal synth ROOT --frames N --seed S`",
        "config": asdict(cfg),
        "stages": state.get("stages", []),
        "torch": str(torch.__version__),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    provenance = json.loads(json.dumps(provenance))  # plain lists / dicts for YAML
    write_card(out / "frustal_det.yaml", onnx_path.name, cfg, score_threshold, provenance)
    return onnx_path
