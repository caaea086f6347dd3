"""Shared test settings: strict shape promotion, small sizes."""

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def default_params():
    import jaxavoid

    return jaxavoid.Params()
