"""Tests for nddqn_jax.networks: MLP init/apply against a numpy forward pass."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nddqn_jax import networks

# One small shape shared by most tests, so they reuse one compiled init.
SMALL_SIZES = (6, 16, 3)


def numpy_forward(params, x, activation=lambda h: np.maximum(h, 0.0)):
    """Reference MLP in float64 numpy: hidden layers activated, output linear."""
    h = np.asarray(x, np.float64)
    layers = [(np.asarray(p.w, np.float64), np.asarray(p.b, np.float64)) for p in params]
    for w, b in layers[:-1]:
        h = activation(np.einsum("...i,io->...o", h, w) + b)
    w, b = layers[-1]
    return np.einsum("...i,io->...o", h, w) + b


def random_params(rng, sizes):
    """Hand-made params (not from `init`), with non-zero biases so bias bugs show."""
    return tuple(
        networks.Dense(
            w=jnp.asarray(rng.normal(size=(n_in, n_out)), jnp.float32),
            b=jnp.asarray(rng.normal(size=(n_out,)), jnp.float32),
        )
        for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True)
    )


@pytest.mark.parametrize("batch_shape", [(), (7,), (3, 5)])
def test_apply_matches_numpy_reference(batch_shape):
    rng = np.random.default_rng(0)
    sizes = (10, 32, 16, 8, 5)
    params = random_params(rng, sizes)
    x = rng.normal(size=(*batch_shape, sizes[0])).astype(np.float32)
    out = networks.apply(params, jnp.asarray(x))
    assert out.shape == (*batch_shape, sizes[-1])
    assert out.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out), numpy_forward(params, x), rtol=1e-4, atol=1e-4)


def test_apply_output_is_linear_and_hidden_layers_rectified():
    # One hidden unit with weight -1: ReLU zeroes it for positive input, so the output
    # is only the output bias; without ReLU it would be 2 * (-1) * 3 + 0.5.
    params = (
        networks.Dense(w=jnp.array([[-1.0]]), b=jnp.array([0.0])),
        networks.Dense(w=jnp.array([[2.0]]), b=jnp.array([0.5])),
    )
    np.testing.assert_allclose(networks.apply(params, jnp.array([3.0])), [0.5])
    # A negative output stays negative: the last layer has no activation.
    np.testing.assert_allclose(networks.apply(params, jnp.array([-3.0])), [6.5])


def test_apply_with_other_activation_matches_numpy():
    rng = np.random.default_rng(1)
    params = random_params(rng, (4, 6, 3))
    x = rng.normal(size=(2, 4)).astype(np.float32)
    out = networks.apply(params, jnp.asarray(x), activation=jnp.tanh)
    np.testing.assert_allclose(
        np.asarray(out), numpy_forward(params, x, np.tanh), rtol=1e-5, atol=1e-5
    )


def test_init_shapes_dtypes_and_zero_bias():
    sizes = networks.q_network_sizes(10, 5)
    assert sizes == (10, 256, 256, 128, 5)
    params = networks.init(jax.random.PRNGKey(0), sizes)
    assert len(params) == 4
    for layer, n_in, n_out in zip(params, sizes[:-1], sizes[1:], strict=True):
        assert isinstance(layer, networks.Dense)
        assert layer.w.shape == (n_in, n_out) and layer.w.dtype == jnp.float32
        assert layer.b.shape == (n_out,) and layer.b.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(layer.b), 0.0)
    expected = 10 * 256 + 256 + 256 * 256 + 256 + 256 * 128 + 128 + 128 * 5 + 5
    assert networks.num_params(params) == expected


@pytest.mark.parametrize("variance_scale", [1.0, 2.0])
def test_init_statistics_match_variance_scaling(variance_scale):
    fan_in, fan_out = 400, 500  # 200k weights: the std estimate is good to ~0.3 %.
    (layer,) = networks.init(
        jax.random.PRNGKey(3), (fan_in, fan_out), variance_scale=variance_scale
    )
    w = np.asarray(layer.w, np.float64)
    target_std = np.sqrt(variance_scale / fan_in)
    assert abs(w.mean()) < 0.02 * target_std
    assert abs(w.std() / target_std - 1.0) < 0.02
    # Truncated at two standard deviations of the underlying (wider) normal, whose
    # std is target / 0.8796 so that the truncated variance hits the target.
    assert np.abs(w).max() <= 2.0 * target_std / 0.87962566 * (1 + 1e-5)
    if variance_scale == 1.0:  # the default is LeCun normal
        (default,) = networks.init(jax.random.PRNGKey(3), (fan_in, fan_out))
        np.testing.assert_array_equal(np.asarray(default.w), np.asarray(layer.w))
    # ...and the tails really are cut: an untruncated normal of 200k draws would
    # exceed 2.2 target-stds about 5 600 times; the truncation bound is 2.27.
    assert np.abs(w).max() > 2.0 * target_std


def test_init_different_keys_give_different_params_same_key_same_params():
    sizes = SMALL_SIZES
    a = networks.init(jax.random.PRNGKey(0), sizes)
    b = networks.init(jax.random.PRNGKey(1), sizes)
    again = networks.init(jax.random.PRNGKey(0), sizes)
    for la, lb, lc in zip(a, b, again, strict=True):
        assert not np.array_equal(np.asarray(la.w), np.asarray(lb.w))
        np.testing.assert_array_equal(np.asarray(la.w), np.asarray(lc.w))
    # Layers draw from different subkeys, so two equal-shaped layers differ too.
    c = networks.init(jax.random.PRNGKey(0), (6, 6, 6))
    assert not np.array_equal(np.asarray(c[0].w), np.asarray(c[1].w))


def test_init_accepts_typed_keys():
    params = networks.init(jax.random.key(0), SMALL_SIZES)
    assert params[0].w.shape == (6, 16)


def test_apply_jit_traces_once(trace_counter):
    params = networks.init(jax.random.PRNGKey(0), SMALL_SIZES)
    jitted, counter = trace_counter(networks.apply)
    x = jnp.ones((4, 6), jnp.float32)
    first = jitted(params, x)
    for i in range(3):
        jitted(params, x + jnp.float32(i))
    assert counter.count == 1
    np.testing.assert_allclose(first, networks.apply(params, x), rtol=1e-6)


def test_init_and_apply_vmap_over_seeds():
    # Several seeds' networks at once, as the trainer does with vmap(train).
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    params = jax.vmap(lambda key: networks.init(key, SMALL_SIZES))(keys)
    assert params[0].w.shape == (3, 6, 16)
    x = jnp.ones((3, 10, 6), jnp.float32)
    out = jax.vmap(networks.apply)(params, x)
    for s in range(3):
        single = jax.tree_util.tree_map(lambda leaf, s=s: np.asarray(leaf)[s], params)
        np.testing.assert_allclose(
            np.asarray(out[s]), numpy_forward(single, np.ones((10, 6))), rtol=1e-5, atol=1e-5
        )


def test_make_q_network_defaults_to_paper_architecture():
    net = networks.make_q_network(obs_size=10, num_actions=5)
    assert net.sizes == (10, 256, 256, 128, 5)
    params = net.init_fn(jax.random.PRNGKey(0))
    q = net.apply_fn(params, jnp.zeros((2, 10), jnp.float32))
    assert q.shape == (2, 5)
    # Zero input and zero biases give exactly zero Q-values: a check that the
    # bound apply_fn uses the same params layout as `apply`.
    np.testing.assert_array_equal(np.asarray(q), 0.0)


def test_make_mlp_uses_configured_activation():
    config = networks.MLPConfig(hidden_sizes=[16], activation="tanh", variance_scale=2.0)
    assert config.hidden_sizes == (16,)
    net = networks.make_mlp(config, 6, 3)
    assert net.sizes == SMALL_SIZES
    params = net.init_fn(jax.random.PRNGKey(2))
    x = np.random.default_rng(0).normal(size=(5, 6)).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(net.apply_fn(params, jnp.asarray(x))),
        numpy_forward(params, x, np.tanh),
        rtol=1e-5,
        atol=1e-5,
    )


@pytest.mark.parametrize(
    "sizes, message",
    [
        ((), "at least an input and an output"),
        ((5,), "at least an input and an output"),
        ((5, 0, 3), r"sizes\[1\] must be >= 1, got 0"),
        ((5, -2), r"sizes\[1\] must be >= 1"),
        ((5, 2.5), r"sizes\[1\] must be an int"),
        ((5, True), r"sizes\[1\] must be an int"),
        (7, "must be a sequence"),
    ],
)
def test_init_rejects_bad_sizes(sizes, message):
    with pytest.raises(ValueError, match=message):
        networks.init(jax.random.PRNGKey(0), sizes)


def test_init_rejects_bad_variance_scale():
    with pytest.raises(ValueError, match="variance_scale"):
        networks.init(jax.random.PRNGKey(0), (2, 2), variance_scale=0.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"hidden_sizes": (256, 0)}, r"hidden_sizes\[1\] must be >= 1"),
        ({"hidden_sizes": 256}, "hidden_sizes must be a sequence"),
        ({"activation": "sigmoid"}, "activation must be one of"),
        ({"variance_scale": -1.0}, "variance_scale must be finite and > 0"),
        ({"variance_scale": float("nan")}, "variance_scale must be finite and > 0"),
    ],
)
def test_mlp_config_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        networks.MLPConfig(**kwargs)


def test_q_network_sizes_rejects_bad_counts():
    with pytest.raises(ValueError, match=r"sizes\[0\] must be >= 1"):
        networks.q_network_sizes(0, 5)
    with pytest.raises(ValueError, match=r"sizes\[4\] must be >= 1"):
        networks.q_network_sizes(10, 0)


def test_apply_rejects_wrong_input_width():
    params = networks.init(jax.random.PRNGKey(0), (4, 3))
    with pytest.raises(ValueError, match=r"\[\.\.\., 4\]"):
        networks.apply(params, jnp.ones((2, 5), jnp.float32))


@pytest.mark.parametrize("batch_shape", [(), (7,), (3, 5)])
def test_gradient_matches_numpy(batch_shape):
    # The weight, bias and input gradients of sum(apply(params, x)), for any leading
    # batch shape, against the float64 hand derivation.
    rng = np.random.default_rng(1)
    sizes = (6, 128, 128, 3)
    params = random_params(rng, sizes)
    params = tuple(networks.Dense(p.w * 0.1, p.b) for p in params)
    x = jnp.asarray(rng.normal(size=(*batch_shape, sizes[0])), jnp.float32)
    loss = lambda p, x: jnp.sum(networks.apply(p, x))  # noqa: E731
    grads, x_grad = jax.jit(jax.grad(loss, argnums=(0, 1)))(params, x)
    # Reference backward in float64: relu'(pre) masks the cotangent layer by layer.
    ws = [np.asarray(p.w, np.float64) for p in params]
    bs = [np.asarray(p.b, np.float64) for p in params]
    h = [np.asarray(x, np.float64).reshape(-1, sizes[0])]
    pre = []
    for w, b in zip(ws[:-1], bs[:-1], strict=True):
        pre.append(h[-1] @ w + b)
        h.append(np.maximum(pre[-1], 0.0))
    dy = np.ones((h[0].shape[0], sizes[-1]))
    for i in reversed(range(len(ws))):
        np.testing.assert_allclose(grads[i].w, h[i].T @ dy, rtol=2e-5, atol=2e-4)
        np.testing.assert_allclose(grads[i].b, dy.sum(0), rtol=2e-5, atol=2e-4)
        dy = dy @ ws[i].T
        if i:
            dy = dy * (pre[i - 1] > 0)
    np.testing.assert_allclose(x_grad.reshape(-1, sizes[0]), dy, rtol=2e-5, atol=2e-4)


def test_dueling_q_network_matches_a_numpy_value_and_advantage_forward():
    """Q = V + A - mean(A) from the last layer's 1 + A outputs (value first), checked
    against a float64 numpy forward pass of hand-made params, and `fold_dueling` gives
    the plain layers that compute the same Q (jax and numpy, with a seed axis)."""
    rng = np.random.default_rng(3)
    sizes = (6, 16, 1 + 4)
    params = random_params(rng, sizes)
    net = networks.make_q_network(6, 4, networks.MLPConfig(hidden_sizes=(16,)), dueling=True)
    assert net.sizes == sizes and jax.tree_util.tree_structure(net.init_fn(
        jax.random.PRNGKey(0))) == jax.tree_util.tree_structure(params)  # fmt: skip
    x = rng.normal(size=(7, 6))
    heads = numpy_forward(params, x)
    want = heads[:, :1] + heads[:, 1:] - heads[:, 1:].mean(axis=1, keepdims=True)
    got = np.asarray(net.apply_fn(params, jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    assert not np.allclose(want, heads[:, 1:], atol=1e-2)  # the value and centring matter
    folded = networks.fold_dueling(params)
    assert isinstance(folded[-1], networks.Dense) and folded[-1].w.shape == (16, 4)
    np.testing.assert_allclose(numpy_forward(folded, x), want, rtol=1e-5, atol=1e-4)
    # numpy (w, b) pairs with a leading seed axis, as an export reads a checkpoint.
    stacked = [(np.stack([np.asarray(p.w)] * 2), np.stack([np.asarray(p.b)] * 2)) for p in params]
    w, b = networks.fold_dueling(stacked)[-1]
    assert w.shape == (2, 16, 4) and b.shape == (2, 4)
    np.testing.assert_allclose(w[1], np.asarray(folded[-1].w), rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="1 \\+ A"):
        networks.fold_dueling(random_params(rng, (6, 1)))
