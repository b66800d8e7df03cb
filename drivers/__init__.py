"""Device drivers: the stage interface and its real backends."""


def make_stage(config, **kw):
    """See ``drivers.stage.make_stage``."""
    from drivers.stage import make_stage as _make

    return _make(config, **kw)
