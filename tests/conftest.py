"""Test configuration: float64 and strict promotion, as diffrax and optimistix run theirs.

Strict promotion makes any silent rank or dtype promotion inside jaxframes an error, so the
suite checks that the library never relies on one. Float32 behaviour is tested explicitly by
passing float32 arrays (the output dtype must follow the input dtype).
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
jax.config.update("jax_numpy_dtype_promotion", "strict")
