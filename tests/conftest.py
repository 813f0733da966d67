import pytest

from observers.model.params import load_params


@pytest.fixture(scope="session")
def params():
    return load_params()


@pytest.fixture(scope="session")
def p(params):
    return params.vector()
