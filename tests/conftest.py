def pytest_configure(config):
    config.addinivalue_line("markers", "mjx: MJX (Brax) environment tests; slow to compile on CPU")
