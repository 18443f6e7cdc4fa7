"""The ICP baseline improves on its centroid/extent initialisation."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from catpose.eval.baselines import UPRIGHT, icp_baseline, initial_pose
from catpose.eval.nocs_metrics import compute_3d_iou, rotation_translation_error
from catpose.geometry import Similarity, sample_surface, vertex_normals
from catpose.shapes import make_instance, template


def test_icp_baseline_improves_on_its_initialisation():
    instance = make_instance("camera", seed=3)  # another camera than the template
    tilt = torch.tensor(Rotation.from_euler("yx", [25, 15], degrees=True).as_matrix())
    truth = Similarity(
        torch.tensor(0.16, dtype=torch.float64),
        UPRIGHT @ tilt,
        torch.tensor([0.03, 0.05, 0.75], dtype=torch.float64),
    )
    mesh = instance.mesh
    generator = torch.Generator().manual_seed(0)
    points = sample_surface(mesh.vertices.double(), mesh.faces, 6000, generator)
    camera = truth.apply(points)
    # visible half: surface normals facing the camera (a convex-ish body, enough here)
    normals = vertex_normals(mesh.vertices.double(), mesh.faces)
    nearest = torch.cdist(points, mesh.vertices.double()).argmin(1)
    facing = ((truth.rotation @ normals[nearest].T).T * camera).sum(1) < 0
    observed = camera[facing]
    size = torch.tensor(mesh.to_trimesh().extents)
    tpl_size = torch.tensor(template("camera").to_trimesh().extents)

    def score(pose):
        iou = compute_3d_iou(
            pose.matrix().numpy(), tpl_size.numpy(), truth.matrix().numpy(), size.numpy(), "camera"
        )
        degrees, cm = rotation_translation_error(
            pose.matrix().numpy(), truth.matrix().numpy(), "camera"
        )
        return iou, degrees, cm

    before = score(initial_pose(observed))
    after = score(icp_baseline(template("camera"), observed))
    assert after[0] > before[0] + 0.05, (before, after)  # IoU
    assert after[2] < before[2], (before, after)  # translation
    assert np.isfinite(after).all()
