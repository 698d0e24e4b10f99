"""Forward kinematics of bcjax.robot against independent references.

References: CPU MuJoCo in float64 on the same XML, the modified-DH table of
PANDA.md evaluated here in numpy float64, and pytorch-kinematics in float64.
bcjax runs in float32, so position tolerances are 1e-6 m (float32 rounding of
~1 m lever arms is ~1e-7 m).
"""

import os
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import PANDA_MD_Q_MAX, PANDA_MD_Q_MIN, dh_fk, mj_site_jacp

import bcjax
import bcjax._util.xla as bx
from bcjax.robot.chain import Q_READY

POS_TOL = 1e-6  # m


# ---------------------------------------------------------------- references


def test_limits_match_panda_md(robot):
    """robot.q_min / q_max equal the PANDA.md limit table (to float32)."""
    np.testing.assert_allclose(np.asarray(robot.q_min), PANDA_MD_Q_MIN, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(robot.q_max), PANDA_MD_Q_MAX, rtol=0, atol=1e-6)


def test_fk_matches_mujoco(robot, fk_jit, q_samples, mj_ref):
    """fk equals CPU MuJoCo's mj_kinematics (site 'ee', float64) on random in-limit q within 1e-6 m."""
    x = np.asarray(fk_jit(robot, jnp.asarray(q_samples)))
    assert x.shape == mj_ref.shape and x.dtype == np.float32
    np.testing.assert_allclose(x, mj_ref, rtol=0, atol=POS_TOL)


def test_fk_matches_dh_table(robot, fk_jit, q_samples):
    """fk equals the PANDA.md modified-DH chain (numpy float64) on random in-limit q within 1e-6 m."""
    x = np.asarray(fk_jit(robot, jnp.asarray(q_samples)))
    np.testing.assert_allclose(x, dh_fk(q_samples), rtol=0, atol=POS_TOL)


@pytest.mark.parametrize(
    "q, expected",
    [(Q_READY, (0.30689, 0.0, 0.59028)), (np.zeros(7), (0.08800, 0.0, 0.92600))],
    ids=["ready", "zero"],
)
def test_fk_check_values(robot, fk_jit, q, expected):
    """fk and the DH reference reproduce PANDA.md's 5-decimal check values within 1e-5 m."""
    np.testing.assert_allclose(dh_fk(q), expected, rtol=0, atol=1e-5)
    x = np.asarray(fk_jit(robot, jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-5)
    np.testing.assert_allclose(x, dh_fk(np.float32(q)), rtol=0, atol=POS_TOL)


def test_fk_matches_pytorch_kinematics(robot, fk_jit, q_samples):
    """fk equals pytorch-kinematics (float64, end link 'hand') on random in-limit q within 1e-6 m."""
    torch = pytest.importorskip("torch")
    pytest.importorskip("pytorch_kinematics")
    from bcjax.bench.peers import PK_END_LINK, pk_chain

    assert PK_END_LINK == "hand"
    chain = pk_chain(torch.float64)
    assert chain.get_joint_parameter_names() == [f"joint{i}" for i in range(1, 8)]
    tf = chain.forward_kinematics(torch.as_tensor(q_samples.astype(np.float64)))
    ref = tf.get_matrix()[:, :3, 3].numpy()
    x = np.asarray(fk_jit(robot, jnp.asarray(q_samples)))
    np.testing.assert_allclose(x, ref, rtol=0, atol=POS_TOL)


def test_fk_mjx_matches_fk(robot, fk_jit, q_samples, mj_ref):
    """fk_mjx (full mjx.kinematics) equals fk, and CPU MuJoCo, within 1e-6 m."""
    q = jnp.asarray(q_samples)
    xm = np.asarray(jax.jit(bcjax.fk_mjx)(robot, q))
    np.testing.assert_allclose(xm, np.asarray(fk_jit(robot, q)), rtol=0, atol=POS_TOL)
    np.testing.assert_allclose(xm, mj_ref, rtol=0, atol=POS_TOL)


def test_fk_pose_position_and_rotation(robot, fk_jit, mj_model, q_samples):
    """fk_pose's position equals fk and its rotation equals MuJoCo's ee site_xmat within 1e-6."""
    q = q_samples[:50]
    p, r = jax.jit(bcjax.fk_pose)(robot, jnp.asarray(q))
    d = mujoco.MjData(mj_model)
    sid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, "ee")
    ref = []
    for qi in q.astype(np.float64):
        d.qpos[:] = qi
        mujoco.mj_kinematics(mj_model, d)
        ref.append(d.site_xmat[sid].reshape(3, 3).copy())
    np.testing.assert_allclose(
        np.asarray(p), np.asarray(fk_jit(robot, jnp.asarray(q_samples)))[:50], rtol=0, atol=POS_TOL
    )
    np.testing.assert_allclose(np.asarray(r), np.stack(ref), rtol=0, atol=1e-6)


# ---------------------------------------------------------------- Jacobians


@pytest.fixture(scope="module")
def jac_q(q_samples):
    """200 of the in-limit samples for the Jacobian tests."""
    return q_samples[:200]


@pytest.fixture(scope="module")
def jac_fwd(robot, jac_q):
    """jax.jacfwd(fk) on jac_q, (200, 3, 7)."""
    f = jax.jit(jax.vmap(jax.jacfwd(bcjax.fk, argnums=1), in_axes=(None, 0)))
    return np.asarray(f(robot, jnp.asarray(jac_q)))


def test_jacfwd_matches_dh_finite_differences(jac_fwd, jac_q):
    """jax.jacfwd(fk) matches float64 central differences of the DH reference within 1e-5 m/rad absolute."""
    # Central differences with h = 1e-6 in float64 are accurate to ~1e-10 here;
    # the float32 Jacobian is off by ~1e-7. Entries are O(1) m/rad, so absolute.
    h = 1e-6
    q = jac_q.astype(np.float64)
    fd = np.empty((len(q), 3, 7))
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        fd[:, :, j] = (dh_fk(q + dq) - dh_fk(q - dq)) / (2 * h)
    np.testing.assert_allclose(jac_fwd, fd, rtol=0, atol=1e-5)


def test_jacfwd_matches_mj_jacsite(mj_model, jac_fwd, jac_q):
    """jax.jacfwd(fk) equals MuJoCo's mj_jacSite (jacp of 'ee') within 1e-5 m/rad."""
    np.testing.assert_allclose(jac_fwd, mj_site_jacp(mj_model, jac_q), rtol=0, atol=1e-5)


def test_fk_jac_matches_mj_jacsite(robot, mj_model, jac_q, mj_ref):
    """bcjax.fk_jac's Jacobian equals mj_jacSite within 1e-5 m/rad and its x equals MuJoCo within 1e-6 m."""
    x, jac = jax.jit(bcjax.fk_jac)(robot, jnp.asarray(jac_q))
    assert x.shape == (len(jac_q), 3) and jac.shape == (len(jac_q), 3, 7)
    np.testing.assert_allclose(np.asarray(jac), mj_site_jacp(mj_model, jac_q), rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(x), mj_ref[: len(jac_q)], rtol=0, atol=POS_TOL)


# ---------------------------------------------------------------- shapes and transforms


@pytest.mark.parametrize("batch", [(), (302,), (2, 3)], ids=["scalar", "N", "AxB"])
def test_fk_batch_shapes(robot, fk_jit, q_samples, mj_ref, batch):
    """fk maps q of shape batch + (7,) to batch + (3,), each row equal to CPU MuJoCo within 1e-6 m."""
    n = int(np.prod(batch, dtype=int))
    q = q_samples[:n].reshape(batch + (7,))
    x = np.asarray(fk_jit(robot, jnp.asarray(q)))
    assert x.shape == batch + (3,)
    np.testing.assert_allclose(x.reshape(-1, 3), mj_ref[:n], rtol=0, atol=POS_TOL)


@pytest.mark.parametrize("batch", [(), (2, 3)], ids=["scalar", "AxB"])
def test_fk_family_batch_shapes(robot, q_samples, mj_ref, batch):
    """fk_pose, fk_jac, fk_jac_pose and fk_mjx map batch + (7,) to batch + their shapes, each row equal to CPU MuJoCo (1e-6 m)."""
    n = int(np.prod(batch, dtype=int))
    q = jnp.asarray(q_samples[:n].reshape(batch + (7,)))
    # Under jax.jit: one compile per function and shape (op-by-op dispatch compiles every primitive: twice the time).
    x_pose, rot = jax.jit(bcjax.fk_pose)(robot, q)
    x_jac, jac = jax.jit(bcjax.fk_jac)(robot, q)
    x_mjx = jax.jit(bcjax.fk_mjx)(robot, q)
    x_jp, rot_jp, jac_jp, jrot_jp = jax.jit(bcjax.robot.fk_jac_pose)(robot, q)
    assert rot.shape == batch + (3, 3) and jac.shape == batch + (3, 7)
    assert rot_jp.shape == batch + (3, 3) and jac_jp.shape == jrot_jp.shape == batch + (3, 7)
    np.testing.assert_allclose(np.asarray(rot_jp), np.asarray(rot), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(jac_jp), np.asarray(jac), rtol=0, atol=1e-6)
    for x in (x_pose, x_jac, x_mjx, x_jp):
        assert x.shape == batch + (3,)
        np.testing.assert_allclose(np.asarray(x).reshape(-1, 3), mj_ref[:n], rtol=0, atol=POS_TOL)


def test_fk_vmap_matches_batched(robot, fk_jit, q_samples):
    """jax.vmap(fk) over rows equals the batched fk under jax.jit within 1e-7 m."""
    q = jnp.asarray(q_samples)
    vmapped = np.asarray(jax.jit(jax.vmap(bcjax.fk, in_axes=(None, 0)))(robot, q))
    np.testing.assert_allclose(vmapped, np.asarray(fk_jit(robot, q)), rtol=0, atol=1e-7)


def test_fk_grad_matches_jacfwd(robot, jac_fwd, jac_q):
    """jax.grad of w . fk(q) is finite and equals w^T jacfwd(fk) within 1e-6."""
    w = jnp.array([0.3, -1.2, 0.7])
    g = jax.jit(jax.vmap(jax.grad(lambda r, q: jnp.dot(w, bcjax.fk(r, q)), argnums=1), in_axes=(None, 0)))
    grads = np.asarray(g(robot, jnp.asarray(jac_q)))
    assert np.isfinite(grads).all()
    np.testing.assert_allclose(grads, np.einsum("i,nij->nj", np.asarray(w), jac_fwd), rtol=0, atol=1e-6)


@pytest.mark.parametrize("fn", [bcjax.fk, bcjax.fk_pose, bcjax.fk_jac, bcjax.fk_mjx], ids=lambda f: f.__name__)
@pytest.mark.parametrize("shape", [(6,), (4, 6), (8,), ()], ids=["6", "4x6", "8", "scalar"])
def test_fk_wrong_last_dim_raises(robot, fn, shape):
    """q whose last dim is not 7 raises ValueError naming q and '(..., 7)'."""
    with pytest.raises(ValueError, match=r"^q must have shape \(\.\.\., 7\)"):
        fn(robot, np.zeros(shape, np.float32))


def test_static_chain_equals_chain_arrays(robot):
    """Robot.chain (the constants fk compiles in) equals chain_pos / chain_rot / joint_axis to float32."""
    pos, rot, axis = (np.array(a, np.float64) for a in robot.chain)
    np.testing.assert_allclose(pos, np.asarray(robot.chain_pos), rtol=0, atol=1e-7)
    np.testing.assert_allclose(rot, np.asarray(robot.chain_rot), rtol=0, atol=1e-7)
    np.testing.assert_allclose(axis, np.asarray(robot.joint_axis), rtol=0, atol=1e-7)


def test_robot_pytree_round_trip_and_cached_metadata(robot, fk_jit, q_samples, mj_ref):
    """A Robot flattens to the MJX model's leaves plus its six arrays, with the same metadata object each time
    (jit's cache then matches by identity); unflattening, tree_map and replace give robots whose fk is unchanged or
    follows the replaced field."""
    leaves, treedef = jax.tree_util.tree_flatten(robot)
    assert len(leaves) == len(jax.tree_util.tree_leaves(robot.mx)) + 6
    assert jax.tree_util.tree_flatten(robot)[1] == treedef
    static_a = robot._flat[1]
    assert jax.tree_util.tree_flatten(robot)[0] == leaves and robot._flat[1] is static_a
    copy = jax.tree_util.tree_map(jnp.copy, robot)
    assert jax.tree_util.tree_structure(copy) == treedef
    np.testing.assert_allclose(np.asarray(fk_jit(copy, jnp.asarray(q_samples))), mj_ref, rtol=0, atol=POS_TOL)
    moved = robot.replace(q_rest=robot.q_rest + 0.1)
    np.testing.assert_allclose(
        np.asarray(jax.tree_util.tree_leaves(moved)[-4]), np.asarray(robot.q_rest) + 0.1, rtol=0, atol=1e-7
    )
    assert jax.tree_util.tree_structure(moved) == treedef  # same metadata by value: no recompilation


@pytest.mark.parametrize("fn", [bcjax.fk, bcjax.fk_pose, bcjax.fk_jac], ids=lambda f: f.__name__)
def test_fk_compiles_without_matrix_products(robot, fn):
    """The compiled chain holds no dot/convolution ops (the scalar form that XLA fuses); fk is one fusion."""
    hlo = jax.jit(fn).lower(robot, jnp.zeros((64, 7), jnp.float32)).compile().as_text()
    assert " dot(" not in hlo and "convolution(" not in hlo
    if fn is bcjax.fk:
        entry = hlo[hlo.index("ENTRY") :]
        assert entry.count(" fusion(") == 1, entry


def test_sincos_poly_matches_float64():
    """sincos_poly is within 1e-7 of float64 cos/sin on [-50, 50] rad, and its derivative is (-sin, cos)."""
    from bcjax.robot.kinematics import sincos_poly

    x = np.linspace(-50.0, 50.0, 200_001, dtype=np.float32)
    c, s = jax.jit(sincos_poly)(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(c), np.cos(x.astype(np.float64)), rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(s), np.sin(x.astype(np.float64)), rtol=0, atol=1e-7)
    dc, ds = jax.vmap(jax.jacfwd(sincos_poly))(jnp.asarray(x[:1000]))
    np.testing.assert_allclose(np.asarray(dc), -np.asarray(s[:1000]), rtol=0, atol=1e-7)  # separate compiles: FMA
    np.testing.assert_allclose(np.asarray(ds), np.asarray(c[:1000]), rtol=0, atol=1e-7)


def test_fk_poly_form_matches_mujoco(robot, mj_model, q_samples, mj_ref, jac_q):
    """fk's GPU form (polynomial sin/cos, barrier), run here on the CPU, equals MuJoCo: x within 1e-6 m, jacfwd 1e-5."""
    from bcjax.robot.kinematics import _fk

    x = np.asarray(jax.jit(lambda q: _fk(robot, q, "poly"))(jnp.asarray(q_samples)))
    np.testing.assert_allclose(x, mj_ref, rtol=0, atol=POS_TOL)
    x2 = np.asarray(jax.jit(lambda q: _fk(robot, q, "poly"))(jnp.asarray(q_samples[:6]).reshape(2, 3, 7)))
    np.testing.assert_allclose(x2.reshape(-1, 3), mj_ref[:6], rtol=0, atol=POS_TOL)
    jac = jax.jit(jax.vmap(jax.jacfwd(lambda q: _fk(robot, q, "poly"))))(jnp.asarray(jac_q))
    np.testing.assert_allclose(np.asarray(jac), mj_site_jacp(mj_model, jac_q), rtol=0, atol=1e-5)


# ---------------------------------------------------------------- bcjax/_xla.py


@pytest.fixture
def fresh_backend(monkeypatch):
    """Pretend JAX's backend has not started yet (it has, in this process)."""
    monkeypatch.setattr(bx, "_backend_started", lambda: False)
    monkeypatch.delenv("BCJAX_KEEP_XLA_FLAGS", raising=False)
    return monkeypatch


def test_xla_flag_appended(fresh_backend):
    """apply_fast_cpu_flags appends the flag to a user's unrelated XLA_FLAGS and returns True."""
    fresh_backend.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert bx.apply_fast_cpu_flags() is True
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=2 --xla_cpu_use_fusion_emitters=false"


def test_xla_flag_set_when_unset(fresh_backend):
    """apply_fast_cpu_flags sets XLA_FLAGS to exactly the flag when XLA_FLAGS is unset."""
    fresh_backend.delenv("XLA_FLAGS", raising=False)
    assert bx.apply_fast_cpu_flags() is True
    assert os.environ["XLA_FLAGS"] == bx.FLAG == "--xla_cpu_use_fusion_emitters=false"


@pytest.mark.parametrize("value", ["--xla_cpu_use_fusion_emitters=true", "--foo=1 --xla_cpu_use_fusion_emitters"])
def test_xla_user_choice_wins(fresh_backend, value):
    """A user's XLA_FLAGS that already mention xla_cpu_use_fusion_emitters are left unchanged."""
    fresh_backend.setenv("XLA_FLAGS", value)
    assert bx.apply_fast_cpu_flags() is False
    assert os.environ["XLA_FLAGS"] == value


@pytest.mark.parametrize("xla_flags", [None, "--foo=1"])
def test_xla_keep_flags_opt_out(fresh_backend, xla_flags):
    """BCJAX_KEEP_XLA_FLAGS=1 leaves XLA_FLAGS untouched (set or unset)."""
    fresh_backend.setenv("BCJAX_KEEP_XLA_FLAGS", "1")
    if xla_flags is None:
        fresh_backend.delenv("XLA_FLAGS", raising=False)
    else:
        fresh_backend.setenv("XLA_FLAGS", xla_flags)
    assert bx.apply_fast_cpu_flags() is False
    assert os.environ.get("XLA_FLAGS") == xla_flags


def test_xla_keep_flags_zero_is_not_opt_out(fresh_backend):
    """BCJAX_KEEP_XLA_FLAGS=0 does not opt out: the flag is still appended."""
    fresh_backend.setenv("BCJAX_KEEP_XLA_FLAGS", "0")
    fresh_backend.setenv("XLA_FLAGS", "--foo=1")
    assert bx.apply_fast_cpu_flags() is True
    assert os.environ["XLA_FLAGS"] == "--foo=1 " + bx.FLAG


def test_xla_backend_started_warns(monkeypatch):
    """If JAX's backend already started, apply_fast_cpu_flags warns and leaves XLA_FLAGS alone."""
    monkeypatch.setattr(bx, "_backend_started", lambda: True)
    monkeypatch.delenv("BCJAX_KEEP_XLA_FLAGS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--foo=1")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert bx.apply_fast_cpu_flags() is False
    assert any("before `import bcjax`" in str(w.message) for w in caught)
    assert os.environ["XLA_FLAGS"] == "--foo=1"


def test_backend_started_detects_this_process():
    """_backend_started() is True here, where jax has already run computations."""
    jnp.zeros(1).block_until_ready()
    assert bx._backend_started() is True


def test_suite_runs_with_fusion_emitter_flag():
    """This test process has xla_cpu_use_fusion_emitters in XLA_FLAGS (conftest imports bcjax before jax)."""
    assert "xla_cpu_use_fusion_emitters" in os.environ.get("XLA_FLAGS", "")


# ---------------------------------------------------------------- loading: the asset lookup and other MJCFs


def _fake_install(root, wheel: bool, checkout: bool):
    """A package dir root/bcjax (returned: the robot.py path) with panda.xml in _assets/panda and/or ../assets/panda."""
    pkg = root / "bcjax"
    pkg.mkdir(parents=True)
    for d, present in ((pkg / "_assets" / "panda", wheel), (root / "assets" / "panda", checkout)):
        d.mkdir(parents=True)
        if present:
            (d / "panda.xml").write_text("<mujoco/>")
        else:  # the folder exists but holds no panda.xml file (a folder of that name does not count)
            (d / "panda.xml").mkdir()
    (pkg / "robot").mkdir()
    return pkg / "robot" / "chain.py"


@pytest.mark.parametrize(
    "wheel, checkout, expected",
    [(True, True, "wheel"), (True, False, "wheel"), (False, True, "checkout")],
    ids=["both", "wheel", "checkout"],
)
def test_assets_dir_lookup_order(tmp_path, monkeypatch, wheel, checkout, expected):
    """_assets_dir returns bcjax/_assets/panda (a wheel) when it holds panda.xml, else ../assets/panda (a checkout)."""
    import bcjax.robot.chain as br

    root = tmp_path.resolve()
    monkeypatch.setattr(br, "__file__", str(_fake_install(root, wheel, checkout)))
    want = root / "bcjax" / "_assets" / "panda" if expected == "wheel" else root / "assets" / "panda"
    assert br._assets_dir() == want


def test_assets_dir_missing_names_both_paths(tmp_path, monkeypatch):
    """With panda.xml in neither place, _assets_dir raises FileNotFoundError naming both folders."""
    import bcjax.robot.chain as br

    root = tmp_path.resolve()
    monkeypatch.setattr(br, "__file__", str(_fake_install(root, False, False)))
    wheel, checkout = root / "bcjax" / "_assets" / "panda", root / "assets" / "panda"
    msg = f"the Panda MJCF is missing: neither {wheel} nor {checkout} holds panda.xml (a broken install?)"
    with pytest.raises(FileNotFoundError) as info:
        br._assets_dir()
    assert str(info.value) == msg


def test_this_checkout_finds_its_assets():
    """In this checkout, ASSETS is <repo>/assets/panda (next to the package) and PANDA_XML its panda.xml."""
    import bcjax.robot.chain as br

    here = os.path.dirname(os.path.dirname(os.path.realpath(br.__file__)))  # bcjax/
    assert br._assets_dir() == br.ASSETS
    assert str(br.ASSETS) == os.path.join(os.path.dirname(here), "assets", "panda")
    assert br.PANDA_XML == br.ASSETS / "panda.xml" and br.PANDA_XML.is_file()


def _chain_xml(n=7, site="ee", extra_joint=None, joint_pos=None, body_before=False):
    """A 7-hinge serial chain MJCF (mixed x/y/z axes, rotated bodies, fixed bodies inside and after the chain).

    Variants for the loader's errors: ``n`` hinges, the site's name, ``extra_joint`` (a body index that
    gets a second joint, "hinge" or "slide"), ``joint_pos`` (a body index whose joint sits off its body
    origin), ``body_before`` (a jointed body ahead of the chain in the tree, so the chain's qpos starts at 1).
    """
    axes = ["0 0 1", "0 1 0", "1 0 0", "0 -1 0", "0 0 1", "1 0 0", "0 1 0"]
    poses = [
        'pos="0 0 0.2"',
        'pos="0.05 0.02 0.1" quat="0.9 0.3 -0.2 0.1"',
        'pos="0 0.1 0.15" euler="0.4 0 0"',
        'pos="0.08 0 0.05" quat="0.7 0 0.7 0"',
        'pos="-0.03 0.12 0" euler="0 0.3 -0.5"',
        'pos="0 0 0.11" quat="0.8 -0.1 0.5 0.3"',
        'pos="0.06 -0.04 0.02"',
    ]
    geom = '<geom type="sphere" size="0.02" mass="0.5"/>'
    open_, close = "", ""
    for i in range(n):
        jpos = ' pos="0.01 0 0"' if joint_pos == i else ""
        extra = (
            f'<joint name="x{i}" type="{extra_joint[1]}" axis="1 0 0"/>' if extra_joint and extra_joint[0] == i else ""
        )
        open_ += (
            f'<body name="b{i}" {poses[i]}><joint name="j{i}" axis="{axes[i]}" range="-{2 + 0.1 * i} {1 + 0.1 * i}"'
            f"{jpos}/>{extra}{geom}"
        )
        close += "</body>"
        if i == 2:  # a fixed body between joints: folded into the next offset
            open_ += '<body name="fixed" pos="0.02 -0.03 0.04" quat="0.6 0.2 0.3 -0.7">'
            close += "</body>"
    hand = (
        f'<body name="hand" pos="0.01 0.02 0.09" euler="0.2 -0.1 0.7"><site name="{site}" pos="0.03 -0.01 0.05" '
        f'quat="0.9 0.1 0.2 0.3"/>{geom}</body>'
    )
    before = f'<body name="other" pos="1 1 0"><joint name="o" axis="0 0 1"/>{geom}</body>' if body_before else ""
    return (
        f'<mujoco model="chain"><compiler angle="radian"/><worldbody>{before}{open_}{hand}{close}</worldbody></mujoco>'
    )


@pytest.fixture(scope="module")
def chain_model(tmp_path_factory):
    """(Robot, CPU MuJoCo model) of _chain_xml(), loaded by bcjax.load_panda and by MuJoCo independently."""
    path = tmp_path_factory.mktemp("chain") / "chain.xml"
    path.write_text(_chain_xml())
    return bcjax.load_panda(str(path)), mujoco.MjModel.from_xml_path(str(path))


def test_load_other_chain_matches_mujoco(chain_model):
    """load_panda on another 7-hinge MJCF (x/y/z axes, rotated and fixed bodies): fk, fk_pose, fk_jac and
    fk_jac_pose equal CPU MuJoCo's site pose and mj_jacSite within 1e-6 m / 1e-5; its limits are the MJCF's."""
    r, m = chain_model
    rng = np.random.default_rng(5)
    q = rng.uniform(-2.0, 1.0, (20, 7)).astype(np.float32)
    d = mujoco.MjData(m)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
    pos, rot, jp, jr = np.empty((20, 3)), np.empty((20, 3, 3)), np.empty((20, 3, 7)), np.empty((20, 3, 7))
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for i, qi in enumerate(q.astype(np.float64)):
        d.qpos[:] = qi
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jacp, jacr, sid)
        pos[i], rot[i], jp[i], jr[i] = d.site_xpos[sid], d.site_xmat[sid].reshape(3, 3), jacp, jacr
    qj = jnp.asarray(q)
    np.testing.assert_allclose(np.asarray(jax.jit(bcjax.fk)(r, qj)), pos, rtol=0, atol=POS_TOL)
    p, rr = jax.jit(bcjax.fk_pose)(r, qj)
    np.testing.assert_allclose(np.asarray(p), pos, rtol=0, atol=POS_TOL)
    np.testing.assert_allclose(np.asarray(rr), rot, rtol=0, atol=1e-6)
    x, jac = jax.jit(bcjax.fk_jac)(r, qj)
    np.testing.assert_allclose(np.asarray(x), pos, rtol=0, atol=POS_TOL)
    np.testing.assert_allclose(np.asarray(jac), jp, rtol=0, atol=1e-5)
    outs = jax.jit(bcjax.robot.fk_jac_pose)(r, qj)
    for got, ref, tol in zip(outs, (pos, rot, jp, jr), (POS_TOL, 1e-6, 1e-5, 1e-5)):
        np.testing.assert_allclose(np.asarray(got), ref, rtol=0, atol=tol)
    np.testing.assert_allclose(np.asarray(r.q_min), -2.0 - 0.1 * np.arange(7), rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(r.q_max), 1.0 + 0.1 * np.arange(7), rtol=0, atol=1e-6)
    assert r.ee_site == sid


def test_load_panda_missing_file_names_it(tmp_path):
    """load_panda on a path that is no file (missing, or a folder) raises FileNotFoundError naming the path."""
    for path in (tmp_path / "nowhere.xml", tmp_path):
        with pytest.raises(FileNotFoundError) as info:
            bcjax.load_panda(path)
        assert str(info.value) == f"Panda MJCF not found: {path}"


@pytest.mark.parametrize(
    "variant, error",
    [
        (dict(site="tool"), "{path} has no site named 'ee'"),
        (dict(n=6), "expected 7 jointed bodies to the ee site, got 6"),
        (dict(extra_joint=(4, "hinge")), "body 'b4' must carry exactly one hinge joint"),
        (dict(extra_joint=(0, "slide")), "body 'b0' must carry exactly one hinge joint"),
        (dict(joint_pos=3), "joint 'j3' must be qpos[3] at its body origin"),
        (dict(body_before=True), "joint 'j0' must be qpos[0] at its body origin"),
    ],
    ids=["no-ee-site", "6-joints", "two-hinges", "slide", "joint-off-origin", "qpos-offset"],
)
def test_load_panda_rejects_other_models(tmp_path, variant, error):
    """An MJCF without the ee site, or whose chain to it is not 7 single hinges at qpos[0..6] at their body
    origins, raises ValueError saying which."""
    path = tmp_path / "bad.xml"
    path.write_text(_chain_xml(**variant))
    with pytest.raises(ValueError) as info:
        bcjax.load_panda(path)
    assert str(info.value) == error.format(path=path)


# ---------------------------------------------------------------- sampling and input guards


def test_sample_q_is_uniform_in_limits(robot, chain_model):
    """sample_q draws shape + (7,) float32 angles inside [q_min, q_max] that fill the range uniformly
    (10k draws: extremes within 1% of the range of each limit, mean within 2%), for the Panda and another MJCF."""
    for r in (robot, chain_model[0]):
        lo, hi = np.asarray(r.q_min, np.float64), np.asarray(r.q_max, np.float64)
        q = np.asarray(bcjax.robot.sample_q(r, jax.random.PRNGKey(0), (100, 100))).reshape(-1, 7)
        assert q.dtype == np.float32 and q.shape == (10_000, 7)
        assert (q >= lo).all() and (q <= hi).all()
        np.testing.assert_allclose(q.min(0), lo, rtol=0, atol=0.01 * (hi - lo).max())
        np.testing.assert_allclose(q.max(0), hi, rtol=0, atol=0.01 * (hi - lo).max())
        np.testing.assert_allclose(q.mean(0), (lo + hi) / 2, rtol=0, atol=0.02 * (hi - lo).max())
    one = bcjax.robot.sample_q(robot, jax.random.PRNGKey(1))
    assert one.shape == (7,)
    assert not np.array_equal(np.asarray(one), np.asarray(bcjax.robot.sample_q(robot, jax.random.PRNGKey(2))))


@pytest.mark.parametrize("kind", ["numpy", "jax", "list"])
def test_check_finite_names_the_first_bad_vector(kind):
    """check_finite raises ValueError naming the argument, the batch index of the first non-finite vector and
    that vector, for numpy, JAX and list input; finite input passes."""
    from bcjax.robot.chain import check_finite

    x = np.zeros((3, 4, 7))
    x[2, 1, 3], x[2, 3, 0] = np.inf, np.nan
    conv = {"numpy": np.asarray, "jax": jnp.asarray, "list": lambda a: a.tolist()}[kind]
    with pytest.raises(ValueError) as info:
        check_finite("q", conv(x))
    assert str(info.value) == f"q has non-finite values at index (2, 1): {x[2, 1]}"
    assert check_finite("q", conv(np.ones((3, 4, 7)))) is None
    with pytest.raises(ValueError, match=r"^v has non-finite values at index \(\): \[ 0\. nan\]$"):
        check_finite("v", conv(np.array([0.0, np.nan])))


def test_check_finite_rejects_non_numbers_and_skips_tracers():
    """check_finite raises ValueError naming the type for non-numeric input, and is a no-op on a tracer."""
    from bcjax.robot.chain import check_finite

    with pytest.raises(ValueError) as info:
        check_finite("q", "abc")
    assert str(info.value) == "q must hold numbers, got str"
    with pytest.raises(ValueError, match="^q must hold numbers, got list$"):
        check_finite("q", [[1.0, 2.0], [3.0]])
    out = jax.jit(lambda a: (check_finite("q", a), a * 2)[1])(jnp.array([1.0, jnp.nan]))
    assert np.isnan(np.asarray(out)[1])


def test_load_panda_fields(mj_model):
    """load_panda() holds the ready pose as q_rest (float32), the CPU MuJoCo model of its file, the ee site, and the
    chain's float32 arrays equal to its static constants (loaded here, not from the session fixture, so that
    mutation testing attributes this test to load_panda)."""
    robot = bcjax.load_panda()
    np.testing.assert_array_equal(np.asarray(robot.q_rest), Q_READY.astype(np.float32))
    assert robot.q_rest.dtype == jnp.float32 and robot.q_min.dtype == robot.q_max.dtype == jnp.float32
    assert isinstance(robot.mj_model, mujoco.MjModel) and robot.mj_model.nq == mj_model.nq
    np.testing.assert_array_equal(robot.mj_model.jnt_range, mj_model.jnt_range)
    assert robot.ee_site == mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, "ee")
    for arr, const, shape in zip(
        (robot.chain_pos, robot.chain_rot, robot.joint_axis), robot.chain, ((8, 3), (8, 3, 3), (7, 3))
    ):
        assert arr.shape == shape and arr.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(arr), np.array(const), rtol=0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(robot.q_min), mj_model.jnt_range[:7, 0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(robot.q_max), mj_model.jnt_range[:7, 1], rtol=0, atol=1e-6)


def test_chain_constants_are_snapped(tmp_path):
    """Robot.chain holds exactly 0, 1 or -1 wherever the MJCF's transforms give them up to rounding (< 1e-12)
    (both models loaded here, not from fixtures, so that mutation testing attributes this test to the loader)."""
    (tmp_path / "chain.xml").write_text(_chain_xml())
    robot = bcjax.load_panda()
    for r in (robot, bcjax.load_panda(tmp_path / "chain.xml")):
        vals = np.concatenate([np.ravel(np.array(a, np.float64)) for a in r.chain])
        near = [v for v in vals if min(abs(v - e) for e in (0.0, 1.0, -1.0)) < 1e-12]
        assert all(v in (0.0, 1.0, -1.0) for v in near)
    pos, rot, axis = robot.chain
    assert sum(v in (1.0, -1.0) for mat in rot for row in mat for v in row) >= 7  # the Panda's 90-degree frames
    assert all(tuple(a) == (0.0, 0.0, 1.0) for a in axis)


@pytest.mark.parametrize("backend, style", [("cpu", "xla"), ("gpu", "poly"), ("tpu", "poly")])
def test_chain_style_follows_the_backend(monkeypatch, backend, style):
    """fk's form is "xla" (jnp.sin/cos) on CPU backends and "poly" (sincos_poly) on the others."""
    from bcjax.robot.kinematics import _style

    monkeypatch.setattr(jax, "default_backend", lambda: backend)
    assert _style() == style


def test_fk_poly_form_has_no_sin_or_cos(robot):
    """fk's "poly" form compiles to multiplies, adds and selects (no sine or cosine op, which the "xla" form has)
    behind an optimization barrier."""
    from bcjax.robot.kinematics import _fk

    def hlo(style):
        return jax.jit(lambda q: _fk(robot, q, style)).lower(jnp.zeros((8, 7), jnp.float32)).as_text()

    assert "sine" not in hlo("poly") and "cosine" not in hlo("poly")
    assert "optimization_barrier" in hlo("poly")  # keeps the chain out of the output stack (see _fk)
    assert "sine" in hlo("xla") and "cosine" in hlo("xla")


def test_fk_integer_input_is_float32(robot):
    """fk, fk_pose and fk_jac take integer angles and compute in float32, as for the same float angles."""
    q_int = np.array([[0, -1, 0, -2, 0, 2, 1], [1, 0, -1, -1, 2, 1, 0]])
    for fn in (bcjax.fk, lambda r, q: bcjax.fk_pose(r, q)[1], lambda r, q: bcjax.fk_jac(r, q)[1]):
        got = fn(robot, q_int)
        assert got.dtype == jnp.float32
        np.testing.assert_allclose(np.asarray(got), np.asarray(fn(robot, q_int.astype(np.float32))), rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    "version, knows",
    [
        ("0.5.2", False),
        ("0.5.3", True),
        ("0.10.2", True),
        ("0.10.2.dev20261201", True),
        ("0.5.3rc1", True),
        ("0.11.0", False),
        ("0.11.2", False),
        ("1.0", False),
    ],
)
def test_xla_flag_only_for_jaxlib_that_knows_it(monkeypatch, version, knows):
    """The fusion-emitter flag is added only for jaxlib 0.5.3 up to (not including) 0.11, whose XLA knows it."""
    monkeypatch.setattr(bx.importlib.metadata, "version", lambda name: version)
    assert bx._jaxlib_knows_flag() is knows
