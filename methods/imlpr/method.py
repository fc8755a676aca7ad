"""ImLPR behind the Method interface: scans -> range images (lprbench.views.range_image) -> ImLPRNet -> 8448-d.

M. Jung, S. Kim, G. Kim, A. Kim et al., "ImLPR: Image-based LiDAR Place Recognition using Vision Foundation
Models", CoRL 2025 (code: github minwoo0611/ImLPR).

Preprocessing, as the released evaluation does it: the 126 x 1022 x 3 range image in [0, 255] (preset from
the scan's format; accumulated submaps use the angle-mode preset), 28 columns of cylindrical wrap padding on
each side (126 x 1078), divided by 255, no mean/std normalisation.

Input settings for the paper's ablations (inputs.py has the choices and why):
  - `channels=reflectivity,range` (any ordered subset of reflectivity, range, normal; ExpA) with
    `channel_fill=zero` (default: the missing slots are zero) or `repeat` (the chosen channels cycled);
  - `input=bev` (ExpB-1): BEVPlace++'s 201 x 201 BEV image zero-padded to 210 x 210 (a 15 x 15 patch grid),
    its one channel filled to three by `channel_fill`; trained without Patch-InfoNCE.
They are part of the model's record (checkpoint and descriptor-cache fingerprint).

Where the exact normal-ratio channel is computed (`normals`, part of the descriptor-cache fingerprint, so the
descriptors of one path are never served for the other; they agree up to k-NN ties):
  - `cpu` (default): in the projection (lprbench.views.normal_ratio), in the loader workers;
  - `device`: on the network's device in `finish` (lprbench.views.deferred_normals: the workers send the image
    without that channel, the scan's points and their pixels; lprbench.views.normal_ratio_torch computes it,
    once per scan for all the yaw sweep's angles). Meant for a GPU, where the workers' CPU would otherwise
    bound the rate; allowed on the CPU too (same numbers, ~20x the CPU path's time: for tests). It needs a
    range image with the normal channel (input=riv). Training and the re-ranker's local features (`local_features`)
    keep computing the channel on the CPU.

Weights (`--set weights=...`):
  - a path: a whole-network checkpoint (the released ImLPR_default.pth or one lprbench trained);
  - unset: the default location, $LPRBENCH_WEIGHTS_DIR/ImLPR_default.pth (LPRBENCH_WEIGHTS_DIR defaults to
    ~/.cache/lprbench/weights);
  - `random`: an untrained network (seeded by `seed`; its backbone from `pretrained` — a DINOv2 / timm file, a
    torch-hub or Hugging Face cache folder, or `timm` — when given), e.g. the baseline of a training run.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any, ClassVar, Sequence

import numpy as np
import torch

from lprbench.data.types import Scan
from lprbench.errors import UnavailableError, UsageError, choices_message
from lprbench.methods.base import LocalFeatures
from lprbench.methods.learned import LearnedConfig, LearnedMethod, modules_present, resolve_device

from . import inputs as network_inputs
from . import patches as patch_geometry
from .network import ImLPRConfig, ImLPRNet

log = logging.getLogger("lprbench.methods.imlpr")

RELEASED_WEIGHTS_FILE = "ImLPR_default.pth"
RANDOM_WEIGHTS = "random"
WRAP_COLUMNS = 28  # 1022 + 2 * 28 = 1078 = 77 patches of 14 px
PRECISIONS = ("fp32", "bf16", "fp16")
NORMALS = ("cpu", "device")  # where the exact normal-ratio channel is computed (module docstring)
_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}
# Settings that change the network's structure: a checkpoint's stored config must agree with them.
_ARCHITECTURE = ("backbone", "adapter_every", "adapter_layout", "num_clusters", "cluster_dim", "token_dim",
                 "input", "channels", "channel_fill")


def default_weights_path() -> Path:
    return Path(os.environ.get("LPRBENCH_WEIGHTS_DIR", "~/.cache/lprbench/weights")).expanduser() / \
        RELEASED_WEIGHTS_FILE


@dataclasses.dataclass
class ImLPRMethodConfig(ImLPRConfig, LearnedConfig):
    batch_size: int = 8
    pretrained: str | None = None  # backbone weights of an untrained network (weights=random)
    precision: str = "fp32"  # fp32 | bf16 | fp16 (autocast, CUDA only)
    preset: str = "auto"  # range-image preset; auto: from the scan's format (+ accumulated)
    normals: str = "cpu"  # cpu | device: where the exact normal-ratio channel is computed (module docstring)

    def __post_init__(self):
        super().__post_init__()
        if self.precision not in PRECISIONS:
            raise UsageError(choices_message("precision", self.precision, PRECISIONS))
        if self.normals not in NORMALS:
            raise UsageError(choices_message("normals (where the normal ratio is computed)", self.normals, NORMALS))
        if self.normals == "device" and (self.input != "riv" or "normal" not in self.channel_names):
            raise UsageError(f"normals=device computes the range image's normal-ratio channel on the network's "
                             f"device, and this model has none (input={self.input}, channels={self.channels})")

    def network_config(self) -> ImLPRConfig:
        return ImLPRConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(ImLPRConfig)})


class ImLPR(LearnedMethod):
    name = "imlpr"
    input = "range_image"
    trainable = True
    needs_weights = True
    gpu = True
    paper = "Jung et al., ImLPR: Image-based LiDAR Place Recognition using Vision Foundation Models, CoRL 2025"
    Config: ClassVar[type[ImLPRMethodConfig]] = ImLPRMethodConfig
    requires = ("timm",)

    def __init__(self, config: ImLPRMethodConfig | None = None):
        config = config or self.Config()
        if config.preset != "auto":
            from lprbench.views.presets import preset

            preset(config.preset)  # an unknown name fails now, listing the valid ones
        device = resolve_device(config.device)
        if config.precision != "fp32" and device.type != "cuda":
            raise UsageError(f"precision={config.precision} needs a CUDA device (this run uses {device})")
        if config.normals == "device" and device.type != "cuda":
            log.warning("normals=device on %s: the normal ratio's torch k-NN runs there about 20x slower than "
                        "normals=cpu, with the same values; it is meant for a GPU", device)
        # The effective weights (a resolved path, or None for an untrained network) are what gets recorded.
        config = dataclasses.replace(config, weights=_resolve_weights(config.weights))
        self._checkpoint = None
        if config.weights is not None:
            from .weights import read_checkpoint

            self._checkpoint = read_checkpoint(config.weights)
            config = _adopt_architecture(config, self._checkpoint.config)
        super().__init__(config)
        if self.config.input == "bev":
            self.input = "bev"  # what run folders record as the method's input

    @classmethod
    def availability(cls, config: ImLPRMethodConfig | None = None) -> tuple[bool, str]:
        found, why = modules_present(*cls.requires)  # weights: the released file's default place, below
        if not found:
            return False, why
        weights = config.weights if config is not None else None
        if weights == RANDOM_WEIGHTS:
            return True, ""
        path = Path(weights).expanduser() if weights else default_weights_path()
        if path.is_file():
            return True, ""
        return False, _missing_weights_message(path)

    @property
    def descriptor_dim(self) -> int:
        return self.config.descriptor_dim

    def build_network(self) -> ImLPRNet:
        from .weights import load_backbone_weights, uninitialised_network

        self.pretrained_sha256 = None
        if self.config.weights is not None:  # load_weights fills every parameter
            return uninitialised_network(self.config.network_config())
        net = ImLPRNet(self.config.network_config())
        if self.config.pretrained:
            self.pretrained_sha256 = load_backbone_weights(net, self.config.pretrained)
        return net

    def load_weights(self, path: str) -> None:
        from .weights import load_state, read_checkpoint

        checkpoint = self._checkpoint if self._checkpoint is not None else read_checkpoint(path)
        self._checkpoint = None  # the tensors now live in the network
        if checkpoint.config is not None:
            stored = checkpoint.config
            differ = [f"{k}={stored[k]!r} (this run: {getattr(self.config, k)!r})"
                      for k in _ARCHITECTURE if k in stored and stored[k] != getattr(self.config, k)]
            if differ:
                raise UsageError(f"{checkpoint.path} was trained with {', '.join(differ)}; pass those settings "
                                 "with --set")
        load_state(self.network, checkpoint.state_dict, checkpoint.path)
        self.weights_sha256 = checkpoint.sha256

    def initialisation(self) -> dict[str, Any]:
        if self.config.weights is not None:
            return {"kind": "checkpoint"}
        return {"kind": "random", "seed": self.config.seed, "pretrained": self.config.pretrained,
                "pretrained_sha256": self.pretrained_sha256}

    def fingerprint(self) -> dict[str, Any]:
        out = super().fingerprint()
        fill = self.config.channel_fill
        if self.config.input == "bev":
            from lprbench.views.bev import BEVConfig

            out["preprocessing"] = {"view": "bev", "bev": dataclasses.asdict(BEVConfig()),
                                    "pad": network_inputs.BEV_PAD, "channel_fill": fill, "scale": 1 / 255}
        else:
            out["preprocessing"] = {"view": "riv", "wrap_columns": WRAP_COLUMNS, "scale": 1 / 255,
                                    "channel_fill": fill, "range_image": self.range_image_configs()}
        return out

    # -- preprocessing -------------------------------------------------------------------------------------

    def preset_name(self, scan: Scan) -> str:
        from lprbench.views.presets import preset_name_for

        return preset_name_for(scan) if self.config.preset == "auto" else self.config.preset

    def view_config(self, name: str):
        """The range-image settings of preset `name` with this model's channels."""
        from lprbench.views.presets import preset

        return dataclasses.replace(preset(name), channels=self.config.channel_names)

    def range_image_configs(self) -> dict[str, Any]:
        """The range-image settings this method uses: the fixed preset, or every preset `auto` may pick."""
        from lprbench.views.presets import PRESETS

        names = list(PRESETS) if self.config.preset == "auto" else [self.config.preset]
        return {name: dataclasses.asdict(self.view_config(name)) for name in names}

    def view(self, scan: Scan) -> np.ndarray:
        """The unpadded network image of one scan, three channels in [0, 255] float32: the range image
        (126, 1022, 3) of the configured channels, or the BEV image (201, 201, 3); filled by channel_fill."""
        if self.config.input == "bev":
            from lprbench.views.bev import bev_image

            image = bev_image(scan)
        else:
            from lprbench.views.range_image import range_image

            image = range_image(scan, self.view_config(self.preset_name(scan)))
        return network_inputs.fill_channels(image, self.config.channel_fill)

    def pad(self, image: np.ndarray) -> np.ndarray:
        """The view as the network takes it: wrap-padded to 126 x 1078 (RIV) or zero-padded to 210 x 210 (BEV)."""
        from lprbench.views.range_image import pad_wrap

        return network_inputs.pad_bev(image) if self.config.input == "bev" else pad_wrap(image, WRAP_COLUMNS)

    def project(self, scans: Sequence[Scan]) -> np.ndarray:
        """Padded network images (B, H, W, 3) float32 in [0, 255], all on the CPU whatever `normals`: range
        images (126 x 1078, channels as configured) or BEV images (210 x 210)."""
        return np.stack([self.padded(self.view(scan)) for scan in scans])

    def padded(self, image: np.ndarray) -> np.ndarray:
        """A view filled to three channels, padded, float32: what the network takes."""
        return self.pad(network_inputs.fill_channels(image, self.config.channel_fill)).astype(np.float32, copy=False)

    def prepare(self, scan: Scan) -> np.ndarray | PendingImage:
        """One scan's padded network image (float32, [0, 255]); with normals=device a PendingImage, whose
        normal channel `finish` computes on the device."""
        if self.config.normals == "device":
            from lprbench.views.deferred_normals import defer_normals

            return self._pending(*defer_normals(scan, self.view_config(self.preset_name(scan))))
        return self.padded(self.view(scan))

    def prepare_yawed(self, scan: Scan, angles_deg: Sequence[float]) -> list[np.ndarray | PendingImage]:
        """The padded image of the scan turned by each angle. Range images compute the exact normal ratio once
        (lprbench.views.yaw.yawed_range_images; with normals=device, once on the device for all the angles:
        lprbench.views.deferred_normals); BEV images are projected again per angle (not re-binned)."""
        if self.config.input == "bev":
            return super().prepare_yawed(scan, angles_deg)
        config = self.view_config(self.preset_name(scan))
        if self.config.normals == "device":
            from lprbench.views.deferred_normals import defer_normals_yawed

            return [self._pending(image, layer) for image, layer in defer_normals_yawed(scan, config, angles_deg)]
        from lprbench.views.yaw import yawed_range_images

        return [self.padded(image) for image in yawed_range_images(scan, config, angles_deg)]

    def _pending(self, image: np.ndarray, layer) -> PendingImage:
        sources = network_inputs.slot_sources(len(self.config.channel_names), self.config.channel_fill)
        normal = self.config.channel_names.index("normal")
        return PendingImage(self.padded(image), tuple(i for i, c in enumerate(sources) if c == normal), layer)

    def finish(self, prepared: Sequence[np.ndarray | PendingImage]) -> np.ndarray:
        return self.embed(self.network_input(prepared))

    def inputs(self, scans: Sequence[Scan]) -> torch.Tensor:
        return self.network_input([self.prepare(scan) for scan in scans])

    def network_input(self, prepared: Sequence[np.ndarray | PendingImage]) -> torch.Tensor:
        """The network's input (B, 3, H, W) in [0, 1] of prepare() results: on the CPU for images; for
        PendingImages on the method's device, their normal channel computed there, wrap-padded and divided by
        255 as images_to_tensor divides the others."""
        pending = [(b, p) for b, p in enumerate(prepared) if isinstance(p, PendingImage)]
        batch = images_to_tensor(np.stack([p.image if isinstance(p, PendingImage) else p for p in prepared]))
        if not pending:
            return batch
        from lprbench.views.range_image import pad_wrap

        batch = self.to_device(batch)
        for b, p in pending:
            batch[b, list(p.slots)] = pad_wrap(p.layer.on(self.device), WRAP_COLUMNS) / 255.0
        return batch

    # -- inference -----------------------------------------------------------------------------------------

    def describe_images(self, images: np.ndarray) -> np.ndarray:
        """Descriptors of padded range images (B, H, W, 3) in [0, 255] (H, W multiples of 14): (B, D) float32."""
        return self.embed(images_to_tensor(images))

    def embed(self, batch: torch.Tensor) -> np.ndarray:
        self.network.eval()
        with torch.inference_mode(), self._autocast():
            _, descriptor = self.network(self.to_device(batch))
        return np.ascontiguousarray(descriptor.float().cpu().numpy())

    # -- local features (geometric re-ranking: lprbench.rerank.imlpr_patches) ------------------------------

    def local_features(self, scans: Sequence[Scan]) -> list[LocalFeatures]:
        """Per scan, the patches of the unpadded 9 x 73 grid that have a range: their local features (unit
        norm, float16 to halve the memory a re-ranker holds: 657 x 384 x 2 B = 0.5 MB a scan at most) and
        their 3-D points (patches.py: median range of the patch, that pixel's direction), ground marked."""
        if self.config.input == "bev":
            raise UsageError("imlpr with input=bev has no range channel to lift its patches to 3-D; patch "
                             "re-ranking needs input=riv")
        from lprbench.views.range_image import range_image

        images, lifted, configs = [], [], []
        for scan in scans:
            config = self.view_config(self.preset_name(scan))
            image = self.view(scan)
            if "range" in config.channels:  # fill_channels keeps the chosen channels in their slots, in order
                ranges = image[..., config.channels.index("range")]
            else:
                ranges = range_image(scan, patch_geometry.range_only(config))[..., 0]
            lifted.append(patch_geometry.patch_points(patch_geometry.range_metres(ranges, config),
                                                      patch_geometry.row_elevations(config),
                                                      patch_geometry.column_azimuths(config.width)))
            images.append(self.pad(image).astype(np.float32, copy=False))
            configs.append(config)
        self.network.eval()
        with torch.inference_mode(), self._autocast():
            maps, _ = self.network(self.to_device(images_to_tensor(np.stack(images))))
        maps = patch_geometry.drop_wrap_columns(maps.float().cpu().numpy(), WRAP_COLUMNS)
        out = []
        for feature_map, (points, has_range), config in zip(maps, lifted, configs):
            cells = np.flatnonzero(has_range)
            features = feature_map.reshape(feature_map.shape[0], -1).T[cells]
            norms = np.linalg.norm(features, axis=1, keepdims=True)
            features = (features / np.where(norms > 0, norms, 1.0)).astype(np.float16)
            out.append(LocalFeatures(features, points[cells], cells.astype(np.int64),
                                     patch_geometry.ground_mask(points[cells], config)))
        return out

    def _autocast(self):
        if self.config.precision == "fp32":
            return torch.autocast(self.device.type, enabled=False)
        return torch.autocast("cuda", dtype=_DTYPES[self.config.precision])


@dataclasses.dataclass
class PendingImage:
    """A padded network image (H, W, 3) float32 whose normal-ratio slots (those the channel fills) are still
    zero, and what computes that channel on a device (lprbench.views.deferred_normals.NormalLayer)."""

    image: np.ndarray
    slots: tuple[int, ...]
    layer: Any
    loader_arrays: ClassVar[tuple[str, ...]] = ("image", "layer")  # sent by a loader worker in shared memory


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) in [0, 255] -> (B, 3, H, W) float32 in [0, 1], as the released evaluation feeds it."""
    return torch.from_numpy(np.ascontiguousarray(np.asarray(images, np.float32).transpose(0, 3, 1, 2)) / 255.0)


def _adopt_architecture(config: ImLPRMethodConfig, stored: dict[str, Any] | None) -> ImLPRMethodConfig:
    """A checkpoint saved by lprbench carries its architecture: every architecture setting left at its default
    takes the stored value, so `run --weights model.pth` rebuilds what `train` trained. A setting given
    explicitly that differs from the stored one is refused when the weights are loaded."""
    if not stored:
        return config
    defaults = ImLPRMethodConfig()
    adopted = {k: stored[k] for k in _ARCHITECTURE
               if k in stored and getattr(config, k) == getattr(defaults, k) and stored[k] != getattr(config, k)}
    return dataclasses.replace(config, **adopted) if adopted else config


def _resolve_weights(weights: str | None) -> str | None:
    """The checkpoint file to load (None for an untrained network); absent -> UnavailableError saying where."""
    if weights == RANDOM_WEIGHTS:
        return None
    path = Path(weights).expanduser() if weights else default_weights_path()
    if not path.is_file():
        raise UnavailableError(f"imlpr {_missing_weights_message(path)}")
    return str(path)


def _missing_weights_message(path: Path) -> str:
    return (f"needs weights ({path} not found): download the released {RELEASED_WEIGHTS_FILE} (the authors' "
            f"Google Drive folder, linked from github.com/minwoo0611/ImLPR) and put it at {default_weights_path()} "
            f"(or in $LPRBENCH_WEIGHTS_DIR), or pass --set weights=FILE (e.g. DIR/model.pth written by `lprbench "
            f"train --method imlpr --dataset SPEC --out DIR`), or --set weights={RANDOM_WEIGHTS} to try the "
            f"pipeline with an untrained network (its results are labelled untrained)")
