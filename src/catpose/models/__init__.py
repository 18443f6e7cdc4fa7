"""The networks, plain PyTorch: 3DGCN, Linformer, PointNet++, DeformNet, RegistrationNet."""

from catpose.models.ablations import (
    POINT_TEMPLATE_SIZE,
    DirectPoseRegressor,
    PointTemplate,
    as_point_template,
    surface_points,
    template_points,
)
from catpose.models.deform import DeformNet, DeformNetConfig
from catpose.models.gcn3d import GCN3DEncoder, GCN3DFeatures, GraphConv, GraphMaxPool, SurfaceConv
from catpose.models.linformer import LinformerAttention, LinformerBlock
from catpose.models.pointnet2 import FeaturePropagation, PointNet2, PointNet2Config, SetAbstraction
from catpose.models.registration import (
    REFIT_SCALES,
    GroupFit,
    Matches,
    RegistrationConfig,
    RegistrationFeatures,
    RegistrationNet,
    RegistrationResult,
    fit_groups,
    match_features,
    register_from_features,
)

__all__ = [
    "POINT_TEMPLATE_SIZE",
    "DirectPoseRegressor",
    "PointTemplate",
    "as_point_template",
    "surface_points",
    "template_points",
    "DeformNet",
    "DeformNetConfig",
    "GCN3DEncoder",
    "GCN3DFeatures",
    "GraphConv",
    "GraphMaxPool",
    "SurfaceConv",
    "LinformerAttention",
    "LinformerBlock",
    "FeaturePropagation",
    "PointNet2",
    "PointNet2Config",
    "SetAbstraction",
    "REFIT_SCALES",
    "GroupFit",
    "Matches",
    "RegistrationConfig",
    "RegistrationNet",
    "RegistrationFeatures",
    "RegistrationResult",
    "fit_groups",
    "match_features",
    "register_from_features",
]
