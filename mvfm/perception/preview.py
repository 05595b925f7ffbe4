"""Drawing helpers of the heads' ``preview`` pictures (:meth:`mvfm.perception.head.Head.preview`).

Every picture is an (H, W, 3) uint8 image that a figure shows as it is: class maps in one colour per class
name (ProcRoom's ``class_palette`` for ProcRoom names, so a predicted class has the colour of its ground
truth in ``mvfm sim render``), depth with ``colorize_depth``, boxes drawn with their class names.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

DEPTH_PICTURE_MAX_M = 8.0
"""Depth pictures use one fixed scale, 0 (bright) to this many metres (dark; ProcRoom's largest rooms are 8 x 6 m),
so that pictures of different frames and heads compare (a per-frame scale turns a wall at any distance black)."""
BOX_PICTURE_MIN_PX = 256
"""Box pictures are drawn on the frame enlarged to at least this width, so that class names stay legible."""


def label_colors(class_names: Sequence[str]) -> np.ndarray:
    """(len(class_names), 3) uint8: ProcRoom's colour of each ProcRoom class name, a fixed colour otherwise.

    ``"background"`` (label 0 of the built-in heads) is black, as ProcRoom's class 0.
    """
    from mvfm.envs.procroom.catalog import CLASS_ID
    from mvfm.envs.procroom.viz import class_palette

    palette = class_palette()
    other = np.random.default_rng(11).integers(40, 255, (len(class_names), 3)).astype(np.uint8)
    colors = np.array([palette[CLASS_ID[n]] if n in CLASS_ID else other[i] for i, n in enumerate(class_names)],
                      dtype=np.uint8).reshape(-1, 3)
    if len(class_names) and class_names[0] == "background":
        colors[0] = 0
    return colors


def depth_picture(depth_m: np.ndarray, frame_hw: tuple[int, int], max_m: float = DEPTH_PICTURE_MAX_M) -> np.ndarray:
    """A depth map in metres, resized to the frame, in ``colorize_depth``'s colours (near bright, ``max_m`` dark)."""
    import cv2

    from mvfm.envs.procroom.viz import colorize_depth

    depth_m = np.asarray(depth_m, np.float32)
    if depth_m.shape[:2] != tuple(frame_hw):
        depth_m = cv2.resize(depth_m, (frame_hw[1], frame_hw[0]), interpolation=cv2.INTER_LINEAR)
    return colorize_depth(depth_m, max_m=max_m)


def boxes_picture(frame: np.ndarray, boxes_xyxy: np.ndarray, names: Sequence[str],
                  boxes_image_hw: tuple[int, int] | None = None) -> np.ndarray:
    """The frame (enlarged to ``BOX_PICTURE_MIN_PX``) with each box and its class name drawn on it.

    Args:
        frame: (H, W, 3) uint8.
        boxes_xyxy: (N, 4) x0, y0, x1, y1 in pixels of an image of size ``boxes_image_hw`` (default: the frame's).
        names: the class name of each box.
        boxes_image_hw: the (height, width) the box coordinates refer to.
    """
    import cv2

    h, w = frame.shape[:2]
    scale = max(1, int(np.ceil(BOX_PICTURE_MIN_PX / w)))
    picture = np.ascontiguousarray(cv2.resize(frame, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST))
    ref_h, ref_w = boxes_image_hw or (h, w)
    factor = np.array([w / ref_w, h / ref_h, w / ref_w, h / ref_h]) * scale
    for box, name in zip(np.asarray(boxes_xyxy, np.float64).reshape(-1, 4), names):
        x0, y0, x1, y1 = (box * factor).round().astype(int)
        cv2.rectangle(picture, (x0, y0), (x1, y1), (255, 255, 0), 1)
        cv2.putText(picture, str(name), (x0 + 2, max(y0 - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1,
                    cv2.LINE_AA)
    return picture
