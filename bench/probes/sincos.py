import jax, jax.numpy as jnp, numpy as np

_PIO2_HI = np.float32(1.5707963705062866)
_PIO2_LO = np.float32(-4.371139000186243e-08)
_TWO_OVER_PI = np.float32(0.6366197723675814)


def sincos(x):
    """(cos x, sin x) from multiplies, adds and selects only (cephes float32 polynomials, Cody-Waite reduction)."""
    k = jnp.round(x * _TWO_OVER_PI)
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    z = r * r
    s = r + r * z * (np.float32(-1.6666654611e-1) + z * (np.float32(8.3321608736e-3) + z * np.float32(-1.9515295891e-4)))
    c = 1.0 - 0.5 * z + z * z * (np.float32(4.166664568298827e-2) + z * (np.float32(-1.388731625493765e-3) + z * np.float32(2.443315711809948e-5)))
    n = k.astype(jnp.int32) & 3
    sin = jnp.where(n == 0, s, jnp.where(n == 1, c, jnp.where(n == 2, -s, -c)))
    cos = jnp.where(n == 0, c, jnp.where(n == 1, -s, jnp.where(n == 2, -c, s)))
    return cos, sin
