"""Readers of external datasets a user has on disk, mapped to ProcRoom's classes and frame size.

The paper pretrains its heads on ADE20K (segmentation), NYU depth and COCO (detection) after style transfer
into the simulator's look. Nothing is downloaded here: these readers take folders the user already has and
yield samples in the shard format of :mod:`mvfm.perception.shards` (``rgb`` (S, S, 3) uint8 and the ground
truth the source provides), centre-cropped to a square and resized to ``frame_size_px``. Style transfer is
applied afterwards by :func:`build_external_dataset`, which stores the result as shards once.

Layouts:

- image + mask folder (segmentation): ``ROOT/images/<stem>.{png,jpg}`` and ``ROOT/masks/<stem>.png`` (8- or
  16-bit label ids of the source dataset), plus a class-map file (JSON or YAML) mapping source label ids to
  ProcRoom class names, e.g. ``{"0": "background", "7": "chair", "12": "bed"}``; unmapped ids become
  ``background``.
- image + depth folder: ``ROOT/images/<stem>.{png,jpg}`` and ``ROOT/depth/<stem>.png`` (16-bit millimetres,
  NYU style) or ``ROOT/depth/<stem>.npy`` (float metres); 0 marks invalid depth and stays 0.
- COCO boxes: an image folder and a COCO ``instances`` JSON; category names are mapped to ProcRoom classes
  by a mapping file or, without one, by equal names (case-insensitive, ``_`` = space); boxes of unmapped
  categories and crowd annotations are dropped.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mvfm.envs.procroom.catalog import CLASS_ID, CLASS_NAMES
from mvfm.perception.shards import param_key, verify_dataset, write_dataset

EXTERNAL_KINDS = ("image_mask", "image_depth", "coco")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_BOXES = 32
"""Boxes per frame kept (largest first), as in the observation contract's padding."""
MIN_BOX_SIZE_PX = 2.0


def _read_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"cannot read image {path}: not an image file or truncated")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _square_crop(height: int, width: int) -> tuple[int, int, int]:
    """(y0, x0, side) of the centred square crop."""
    side = min(height, width)
    return (height - side) // 2, (width - side) // 2, side


def _crop_resize(array: np.ndarray, size: int, interpolation: int) -> np.ndarray:
    y0, x0, side = _square_crop(*array.shape[:2])
    crop = np.ascontiguousarray(array[y0 : y0 + side, x0 : x0 + side])
    return cv2.resize(crop, (size, size), interpolation=interpolation)


def _images(root: Path) -> list[Path]:
    folder = root / "images"
    if not folder.is_dir():
        raise FileNotFoundError(f"{root} has no images/ folder; expected ROOT/images/<stem>.png|jpg")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ValueError(f"{folder} holds no .png/.jpg images")
    return files


def _load_mapping(path: str | Path) -> dict[str, str]:
    file = Path(path)
    if not file.is_file():
        raise FileNotFoundError(f"class-map file {file} does not exist")
    text = file.read_text()
    if file.suffix.lower() in (".yaml", ".yml"):
        from omegaconf import OmegaConf

        mapping = OmegaConf.to_container(OmegaConf.create(text))
    else:
        mapping = json.loads(text)
    if not isinstance(mapping, dict):
        raise ValueError(f"class-map file {file} must hold a mapping source label -> ProcRoom class name")
    out = {str(k): str(v) for k, v in mapping.items()}
    unknown = sorted({v for v in out.values() if v not in CLASS_ID})
    if unknown:
        raise ValueError(
            f"class-map file {file} maps to unknown ProcRoom classes {unknown}; valid names: {', '.join(CLASS_NAMES)}"
        )
    return out


def read_image_mask_folder(root: str | Path, class_map: str | Path, frame_size_px: int) -> Iterator[dict]:
    """Segmentation samples (``rgb``, ``semantic``) from ``ROOT/images`` + ``ROOT/masks``."""
    root = Path(root)
    mapping = _load_mapping(class_map)
    try:
        lut_items = {int(k): CLASS_ID[v] for k, v in mapping.items()}
    except ValueError as exc:
        raise ValueError(f"class-map {class_map}: source labels must be integers (mask values): {exc}") from exc
    lut = np.zeros(65536, np.uint8)  # unmapped source ids -> background (0)
    for src, dst in lut_items.items():
        lut[src] = dst
    for image_path in _images(root):
        mask_path = root / "masks" / f"{image_path.stem}.png"
        if not mask_path.is_file():
            raise FileNotFoundError(f"image {image_path.name} has no mask {mask_path}")
        mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED)
        if mask is None or mask.ndim != 2:
            raise ValueError(f"mask {mask_path} must be a single-channel 8- or 16-bit PNG of label ids")
        rgb = _read_rgb(image_path)
        if rgb.shape[:2] != mask.shape:
            raise ValueError(f"mask {mask_path} is {mask.shape}, its image {rgb.shape[:2]}")
        yield {
            "rgb": _crop_resize(rgb, frame_size_px, cv2.INTER_AREA),
            "semantic": _crop_resize(lut[mask.astype(np.intp)], frame_size_px, cv2.INTER_NEAREST),
        }


def read_image_depth_folder(
    root: str | Path, frame_size_px: int, depth_png_scale_m: float = 0.001
) -> Iterator[dict]:
    """Depth samples (``rgb``, ``depth`` metres) from ``ROOT/images`` + ``ROOT/depth`` (.png mm or .npy m)."""
    root = Path(root)
    for image_path in _images(root):
        png, npy = root / "depth" / f"{image_path.stem}.png", root / "depth" / f"{image_path.stem}.npy"
        if npy.is_file():
            depth = np.load(npy).astype(np.float32)
        elif png.is_file():
            raw = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                raise ValueError(f"depth {png} must be a single-channel 16-bit PNG (millimetres)")
            depth = raw.astype(np.float32) * depth_png_scale_m
        else:
            raise FileNotFoundError(f"image {image_path.name} has no depth map {png} or {npy}")
        rgb = _read_rgb(image_path)
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"depth map of {image_path.name} is {depth.shape}, the image {rgb.shape[:2]}")
        yield {
            "rgb": _crop_resize(rgb, frame_size_px, cv2.INTER_AREA),
            # Nearest keeps invalid zeros from being averaged into valid depths.
            "depth": _crop_resize(depth, frame_size_px, cv2.INTER_NEAREST).astype(np.float32),
        }


def _category_mapping(categories: list[dict], category_map: str | Path | None) -> dict[int, int]:
    if category_map is not None:
        by_name = _load_mapping(category_map)
        return {c["id"]: CLASS_ID[by_name[c["name"]]] for c in categories if c["name"] in by_name}
    norm = {n.lower(): i for i, n in enumerate(CLASS_NAMES)}
    out = {}
    for c in categories:
        key = c["name"].lower().replace("_", " ")
        if key in norm and norm[key] != 0:
            out[c["id"]] = norm[key]
    return out


def read_coco_boxes(
    images_dir: str | Path, annotations: str | Path, frame_size_px: int, category_map: str | Path | None = None
) -> Iterator[dict]:
    """Detection samples (``rgb``, ``boxes``, ``box_classes``) from a COCO instances JSON."""
    from pycocotools.coco import COCO

    images_dir, annotations = Path(images_dir), Path(annotations)
    if not annotations.is_file():
        raise FileNotFoundError(f"COCO annotation file {annotations} does not exist")
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints progress lines
        coco = COCO(str(annotations))
    mapping = _category_mapping(coco.loadCats(coco.getCatIds()), category_map)
    if not mapping:
        names = [c["name"] for c in coco.loadCats(coco.getCatIds())]
        raise ValueError(
            f"no COCO category of {annotations} maps to a ProcRoom class (categories: {names}); give a "
            f"category-map file (COCO name -> one of {', '.join(CLASS_NAMES[1:])})"
        )
    for image_id in sorted(coco.getImgIds()):
        info = coco.loadImgs(image_id)[0]
        path = images_dir / info["file_name"]
        if not path.is_file():
            raise FileNotFoundError(f"COCO image {info['file_name']} not found in {images_dir}")
        rgb = _read_rgb(path)
        y0, x0, side = _square_crop(*rgb.shape[:2])
        scale = frame_size_px / side
        rows = []
        for ann in coco.loadAnns(coco.getAnnIds(imgIds=image_id, iscrowd=False)):
            if ann["category_id"] not in mapping:
                continue
            x, y, w, h = ann["bbox"]
            box = np.array([x - x0, y - y0, x - x0 + w, y - y0 + h], np.float64)
            box = np.clip(box, 0, side) * scale
            if box[2] - box[0] >= MIN_BOX_SIZE_PX and box[3] - box[1] >= MIN_BOX_SIZE_PX:
                rows.append((*box, mapping[ann["category_id"]]))
        rows.sort(key=lambda r: -(r[2] - r[0]) * (r[3] - r[1]))
        boxes = np.full((MAX_BOXES, 4), -1.0, np.float32)
        classes = np.full((MAX_BOXES,), -1, np.int16)
        for i, row in enumerate(rows[:MAX_BOXES]):
            boxes[i] = row[:4]
            classes[i] = row[4]
        yield {"rgb": _crop_resize(rgb, frame_size_px, cv2.INTER_AREA), "boxes": boxes, "box_classes": classes}


def ground_truth_of(kind: str) -> tuple[str, ...]:
    """The ground-truth keys an external source provides (``semantic``, ``depth`` or ``boxes``)."""
    table = {"image_mask": ("semantic",), "image_depth": ("depth",), "coco": ("boxes",)}
    if kind not in table:
        raise ValueError(f"unknown external dataset kind {kind!r}; choose from {', '.join(EXTERNAL_KINDS)}")
    return table[kind]


# -- converted into shards ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExternalSpec:
    """An external dataset on disk, converted once into the simulator's style (read by the readers above)."""

    kind: str
    path: str
    class_map: str | None = None
    annotations: str | None = None
    style: str = "reinhard"
    fda_beta: float = 0.05
    depth_png_scale_m: float = 0.001

    def ground_truth(self) -> tuple[str, ...]:
        return ground_truth_of(self.kind)


def _files_fingerprint(paths: Iterable[Path]) -> list[list[Any]]:
    out = []
    for root in paths:
        files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
        out += [[str(p), p.stat().st_size, int(p.stat().st_mtime)] for p in files]
    return out


def build_external_dataset(
    ext: ExternalSpec, frame_size_px: int, references: np.ndarray, reference_key: str, cache_dir: str | Path,
    *, rebuild: bool = False, shard_size: int = 256, log: bool = True,
) -> Path:
    """Read an external dataset, style-transfer its images towards ``references`` and store it as shards."""
    from mvfm.perception.style import StyleTransfer

    if not Path(ext.path).exists():
        raise FileNotFoundError(f"external dataset path {ext.path} does not exist")
    watched = [Path(p) for p in (ext.path, ext.class_map, ext.annotations) if p]
    params = {**asdict(ext), "frame_size_px": frame_size_px, "reference": reference_key,
              "files": _files_fingerprint(watched), "shard_size": shard_size}
    final = Path(cache_dir) / f"external-{ext.kind}-{param_key(params)}"
    if final.exists() and not rebuild:
        verify_dataset(final)
        return final
    if ext.kind == "image_mask":
        if not ext.class_map:
            raise ValueError(f"external image_mask dataset {ext.path} needs class_map (source id -> ProcRoom class)")
        samples = read_image_mask_folder(ext.path, ext.class_map, frame_size_px)
    elif ext.kind == "image_depth":
        samples = read_image_depth_folder(ext.path, frame_size_px, ext.depth_png_scale_m)
    elif ext.kind == "coco":
        if not ext.annotations:
            raise ValueError(f"external coco dataset {ext.path} needs annotations (the instances JSON)")
        samples = read_coco_boxes(ext.path, ext.annotations, frame_size_px, ext.class_map)
    else:
        raise ValueError(f"unknown external dataset kind {ext.kind!r}; choose from {', '.join(EXTERNAL_KINDS)}")
    transfer = StyleTransfer(ext.style, list(references), ext.fda_beta, frame_size_px)

    def styled() -> Iterator[dict]:
        for sample in samples:
            yield {**sample, "rgb": transfer(sample["rgb"])}

    if log:
        print(f"mvfm: converting external {ext.kind} dataset {ext.path} ({ext.style} style) -> {final}", file=sys.stderr)
    return write_dataset(final, {"train": styled()}, params, shard_size, {"kind": "external"})
