"""Readers of external datasets on tiny fixtures written here, and their conversion into shards."""

import json

import cv2
import numpy as np
import pytest

from mvfm.envs.procroom.catalog import CLASS_ID
from mvfm.perception.external import (
    ExternalSpec,
    build_external_dataset,
    read_coco_boxes,
    read_image_depth_folder,
    read_image_mask_folder,
)
from mvfm.perception.shards import load_part
from mvfm.perception.style import rgb_to_lab


def write_rgb(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def test_image_mask_folder_maps_source_labels_and_crops_to_square(tmp_path):
    h, w = 40, 60  # landscape: the centred 40x40 square is x 10..50
    rgb = np.full((h, w, 3), 100, np.uint8)
    mask = np.zeros((h, w), np.uint8)
    mask[:, 10:30] = 7  # -> chair
    mask[:, 30:50] = 12  # -> bed
    mask[:, :10] = 9  # outside the crop
    mask[0:5, 10:50] = 99  # unmapped -> background
    write_rgb(tmp_path / "ds/images/a.png", rgb)
    (tmp_path / "ds/masks").mkdir()
    assert cv2.imwrite(str(tmp_path / "ds/masks/a.png"), mask)
    (tmp_path / "map.json").write_text(json.dumps({"7": "chair", "12": "bed", "9": "sofa"}))
    [sample] = list(read_image_mask_folder(tmp_path / "ds", tmp_path / "map.json", 20))
    assert sample["rgb"].shape == (20, 20, 3) and sample["semantic"].shape == (20, 20)
    sem = sample["semantic"]
    assert set(np.unique(sem)) == {0, CLASS_ID["chair"], CLASS_ID["bed"]}  # sofa was cropped away
    assert (sem[5:, :10] == CLASS_ID["chair"]).all() and (sem[5:, 10:] == CLASS_ID["bed"]).all()
    assert (sem[:2] == 0).all()


def test_class_map_with_unknown_class_names_the_valid_ones(tmp_path):
    write_rgb(tmp_path / "ds/images/a.png", np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "map.json").write_text(json.dumps({"1": "spaceship"}))
    with pytest.raises(ValueError, match="spaceship.*valid names: background"):
        list(read_image_mask_folder(tmp_path / "ds", tmp_path / "map.json", 16))


def test_image_depth_folder_reads_png_millimetres_and_npy_metres(tmp_path):
    (tmp_path / "ds/depth").mkdir(parents=True)
    write_rgb(tmp_path / "ds/images/a.png", np.zeros((32, 32, 3), np.uint8))
    write_rgb(tmp_path / "ds/images/b.jpg", np.zeros((32, 32, 3), np.uint8))
    mm = np.full((32, 32), 2500, np.uint16)
    mm[:4] = 0  # invalid
    cv2.imwrite(str(tmp_path / "ds/depth/a.png"), mm)
    np.save(tmp_path / "ds/depth/b.npy", np.full((32, 32), 1.75, np.float32))
    a, b = list(read_image_depth_folder(tmp_path / "ds", 16))
    np.testing.assert_allclose(a["depth"][2:], 2.5)
    assert (a["depth"][:2] == 0).all()  # invalid stays invalid, never blended
    np.testing.assert_allclose(b["depth"], 1.75)
    assert a["depth"].dtype == np.float32


def test_missing_depth_names_the_image(tmp_path):
    write_rgb(tmp_path / "ds/images/lonely.png", np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "ds/depth").mkdir()
    with pytest.raises(FileNotFoundError, match="lonely.png"):
        list(read_image_depth_folder(tmp_path / "ds", 16))


def coco_fixture(tmp_path):
    write_rgb(tmp_path / "coco/img1.jpg", np.full((50, 100, 3), 80, np.uint8))  # crop: x 25..75
    coco = {
        "images": [{"id": 1, "file_name": "img1.jpg", "width": 100, "height": 50}],
        "categories": [{"id": 1, "name": "bed"}, {"id": 2, "name": "couch"}, {"id": 3, "name": "person"}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 1, "bbox": [30, 10, 20, 20], "area": 400, "iscrowd": 0},
            {"id": 2, "image_id": 1, "category_id": 2, "bbox": [50, 5, 40, 30], "area": 1200, "iscrowd": 0},
            {"id": 3, "image_id": 1, "category_id": 3, "bbox": [26, 0, 10, 10], "area": 100, "iscrowd": 0},
            {"id": 4, "image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100, "iscrowd": 0},
        ],
    }
    (tmp_path / "ann.json").write_text(json.dumps(coco))
    return tmp_path / "coco", tmp_path / "ann.json"


def test_coco_boxes_map_names_crop_and_scale(tmp_path):
    images, ann = coco_fixture(tmp_path)
    (tmp_path / "cats.json").write_text(json.dumps({"bed": "bed", "couch": "sofa"}))
    [sample] = list(read_coco_boxes(images, ann, 100, tmp_path / "cats.json"))
    keep = sample["box_classes"] >= 0
    boxes, classes = sample["boxes"][keep], sample["box_classes"][keep]
    # scale 2 (50 px crop -> 100 px); couch clipped at the crop's right edge; person unmapped; box 4 cropped away
    assert classes.tolist() == [CLASS_ID["sofa"], CLASS_ID["bed"]]  # largest first
    np.testing.assert_allclose(boxes[0], [50, 10, 100, 70])
    np.testing.assert_allclose(boxes[1], [10, 20, 50, 60])


def test_coco_without_a_map_matches_equal_names(tmp_path):
    images, ann = coco_fixture(tmp_path)
    [sample] = list(read_coco_boxes(images, ann, 50))
    assert sample["box_classes"][sample["box_classes"] >= 0].tolist() == [CLASS_ID["bed"]]


def test_external_dataset_is_style_transferred_into_shards(tmp_path):
    rng = np.random.default_rng(0)
    (tmp_path / "ds/depth").mkdir(parents=True)
    for i in range(3):
        write_rgb(tmp_path / f"ds/images/{i}.png", rng.integers(0, 80, (32, 32, 3), dtype=np.uint8))
        np.save(tmp_path / f"ds/depth/{i}.npy", np.full((32, 32), 2.0, np.float32))
    references = rng.integers(150, 255, (4, 32, 32, 3), dtype=np.uint8)
    spec = ExternalSpec("image_depth", str(tmp_path / "ds"), style="reinhard")
    folder = build_external_dataset(spec, 32, references, "ref", tmp_path / "cache", log=False)
    arrays = load_part(folder, "train")
    assert arrays["rgb"].shape == (3, 32, 32, 3) and arrays["depth"].shape == (3, 32, 32)
    ref_mean = np.concatenate([rgb_to_lab(r).reshape(-1, 3) for r in references]).mean(0)
    for image in arrays["rgb"]:
        np.testing.assert_allclose(rgb_to_lab(image).reshape(-1, 3).mean(0), ref_mean, atol=1.5)
    again = build_external_dataset(spec, 32, references, "ref", tmp_path / "cache", log=False)
    assert again == folder
