"""OverlapTransformer: shapes for 16/32/64/126 rows, column-shift invariance, the stack's receptive field,
NetVLAD-Loupe against the formula, the authors' checkpoint layout."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from lprbench.errors import UsageError
from lprbench.methods.overlaptransformer import (COMPRESSION, OverlapTransformer, OverlapTransformerConfig,
                                                 compressed_height, resize_rows)

TINY = dict(d_model=32, heads=2, feedforward=64, features=64, clusters=8, output_dim=16)


@pytest.fixture(scope="module")
def tiny() -> OverlapTransformer:
    return OverlapTransformer(OverlapTransformerConfig(**TINY))


def range_like(batch: int, rows: int, width: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    image = torch.rand(batch, 1, rows, width, generator=g)
    return image * (torch.rand(batch, 1, rows, width, generator=g) > 0.2)  # some empty pixels


@pytest.mark.parametrize("rows", [16, 32, 64, 126])
def test_shape_and_unit_norm_for_every_sensor_height(tiny, rows):
    with torch.no_grad():
        d = tiny.network(range_like(2, rows, 96))
    assert d.shape == (2, 16)
    assert torch.allclose(d.norm(dim=1), torch.ones(2), atol=1e-5)


@pytest.mark.parametrize("shift", [1, 17, 48, 95])
def test_invariant_to_integer_column_shifts(tiny, shift):
    x = range_like(2, 126, 96)
    with torch.no_grad():
        assert (tiny.network(x) - tiny.network(torch.roll(x, shift, dims=3))).abs().max() < 1e-5


def test_invariant_to_any_column_permutation_at_full_width():
    """Full-size model (d 256, 1024 features, 64 clusters, 1022 columns): a random permutation of the columns,
    which covers lprbench's 1021-column yaw period with its always-empty column 1021."""
    method = OverlapTransformer(OverlapTransformerConfig(feedforward=256))
    x = range_like(1, 126, 1022, seed=3)
    perm = torch.randperm(1022, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        assert (method.network(x) - method.network(x[..., perm])).abs().max() < 1e-5


def test_stack_heights():
    """Computed by hand from the kernels and strides (no padding): 64 -> 60 29 14 6 3 2 1 1 1 1 1."""
    assert compressed_height(64) == 1 and compressed_height(126) == 1 and compressed_height(32) == 1
    assert compressed_height(26) == 0 and compressed_height(27) == 1  # 16 rows cannot run the stack as is
    assert [c[1] for c in COMPRESSION] == [5, 3, 3, 3, 2, 1, 1, 1, 1, 1, 1]


def test_only_the_top_27_of_64_rows_reach_the_descriptor(tiny):
    """The stack's one output row sees input rows 0..26 only: rows 27..63 change nothing."""
    x = range_like(1, 64, 96)
    y = x.clone()
    y[:, :, 27:] = torch.rand_like(y[:, :, 27:])
    z = x.clone()
    z[:, :, 26] += 0.5
    with torch.no_grad():
        assert torch.equal(tiny.network(x), tiny.network(y))
        assert not torch.allclose(tiny.network(x), tiny.network(z))


def test_rows_are_resized_per_column():
    x = torch.arange(2 * 126 * 5, dtype=torch.float32).reshape(1, 2, 126, 5)
    down = resize_rows(x, 63)
    assert down.shape == (1, 2, 63, 5)
    assert torch.allclose(down[0, 0, 0], (x[0, 0, 0] + x[0, 0, 1]) / 2)  # area: pairs of rows averaged
    up = resize_rows(torch.ones(1, 1, 16, 4), 64)
    assert up.shape == (1, 1, 64, 4) and torch.allclose(up, torch.ones_like(up))


def test_netvlad_loupe_matches_the_formula(tiny):
    """v_k = sum_i a_ik x_i - (sum_i a_ik) c_k, a = softmax(x W + b); intra-norm over features, L2, then
    projection and context gating g = y * sigmoid(y G + b_g)."""
    layer = tiny.network.net_vlad
    x = F.normalize(torch.randn(2, 11, 64), dim=2)
    with torch.no_grad():
        got = layer(x)
        a = torch.softmax(x @ layer.cluster_weights + layer.cluster_biases, dim=2)  # (B, N, K)
        v = torch.einsum("bnk,bnf->bfk", a, x) - a.sum(1)[:, None, :] * layer.cluster_weights2
        v = F.normalize(F.normalize(v, dim=1).flatten(1), dim=1)
        y = v @ layer.hidden1_weights
        gates = layer.context_gating
        expected = y * torch.sigmoid(y @ gates.gating_weights + gates.gating_biases)
    assert torch.allclose(got, expected, atol=1e-6)


def test_authors_checkpoint_with_their_unused_modules_loads(tmp_path, tiny):
    state = {k: v.clone() + 0.5 for k, v in tiny.network.state_dict().items()}
    unused = {"bn1.weight": torch.ones(16), "bnLast2.running_mean": torch.zeros(1024),
              "linear.weight": torch.zeros(256, 3), "bnl3.bias": torch.zeros(256),
              "net_vlad.bn2.weight": torch.ones(256)}
    path = tmp_path / "pretrained_overlap_transformer.pth.tar"
    torch.save({"epoch": 1, "state_dict": {**state, **unused}, "optimizer": {}}, path)
    loaded = OverlapTransformer(OverlapTransformerConfig(**TINY, weights=str(path)))
    assert torch.equal(loaded.network.conv1.weight, state["conv1.weight"])
    assert torch.equal(loaded.network.net_vlad.hidden1_weights, state["net_vlad.hidden1_weights"])


def test_config_checks():
    with pytest.raises(UsageError, match="rows=20"):
        OverlapTransformerConfig(rows=20)
    with pytest.raises(UsageError):
        OverlapTransformerConfig(d_model=30, heads=4)
