import os

# as the footfall command (footfall/cli.py): single-threaded BLAS, set before numpy loads
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="session")
def _multicast_stays_on_loopback():
    """python-can's stock udp_multicast socket joins its group on INADDR_ANY and sends on the
    default route; every one a test builds gets footfall's loopback socket instead (DESIGN.md,
    "Network traffic stays on the host")."""
    try:
        from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus
        from footfall.hal.can.udp import _InterfaceMulticast
    except ImportError:
        yield
        return
    saved = GeneralPurposeUdpMulticastBus._create_socket
    GeneralPurposeUdpMulticastBus._create_socket = _InterfaceMulticast._create_socket
    GeneralPurposeUdpMulticastBus.interface = "127.0.0.1"
    yield
    GeneralPurposeUdpMulticastBus._create_socket = saved
    del GeneralPurposeUdpMulticastBus.interface


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="run the slow suites (long simulations); CI sets this")


def pytest_configure(config):
    if os.environ.get("FOOTFALL_RUN_SLOW") == "1":
        config.option.run_slow = True


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow suite: pass --run-slow (CI does)")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def hyq():
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    return RobotModel(load_robot("hyq"))


@pytest.fixture(scope="module")
def cfg():
    """HyQ's description, fresh for each test module (a module may change it)."""
    from footfall.robots import load_robot
    return load_robot("hyq")


@pytest.fixture(scope="session")
def model(hyq):
    """HyQ's model (the session's ``hyq``)."""
    return hyq


@pytest.fixture(scope="session")
def pegasus():
    from footfall.robots import load_robot
    from footfall.robots.model import RobotModel
    return RobotModel(load_robot("pegasus"))


@pytest.fixture(scope="session")
def play_filter():
    """``play(model, truth, noise, params=None, seed=0, **kw)``: ``estimation.synthetic.run_filter``
    through the simulator's sensor models (``SensorSuite(noise, seed)``)."""
    from footfall.estimation.synthetic import run_filter
    from footfall.sim_backends.sensors import SensorSuite

    def play(model, truth, noise, params=None, seed=0, **kw):
        return run_filter(model, truth, SensorSuite(noise, seed), params, seed=seed, **kw)
    return play
