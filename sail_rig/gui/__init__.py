"""The operator's window (PySide6 + pyqtgraph): ``sail-rig gui [--sim | --config RIG.toml]``.

Modules: ``main_window`` (layout, the redraw timer, closing), ``image_panel``
(live image, peaks, model curve, sun vector), ``stage_panel``, ``survey_panel``,
``skymap``, ``results_panel`` (run files, calibration), ``messages``,
``worker`` (background threads, the survey runner, ``build_survey``) and
``analysis`` (estimation, no Qt).
"""
