"""Pure JIT-compiled array kernels (jax and numpy only), installed as ``evproc.kernels``.

float64 is enabled so references and geometry can run in double precision; hot kernels choose
float32/int32 explicitly. Event times enter kernels as int32 microsecond offsets from a window
start (absolute int64 times stay in the layers above).
"""

import jax

jax.config.update("jax_enable_x64", True)
