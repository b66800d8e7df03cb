"""The operator's window (PySide6 + pyqtgraph): ``sail-rig gui [--sim | --config RIG.toml]``.

Modules: ``main_window`` (layout, the redraw timer, closing), ``image_panel``
(live image, peaks, model curve, sun vector), ``stage_panel``, ``survey_panel``,
``skymap``, ``results_panel`` (run files, calibration), ``messages``,
``worker`` (background threads; the survey runner and what Start and Resume do
before the first move: ``prepare_survey``, ``prepare_resume``), ``planner`` (plans
solved in a child process, no Qt) and ``analysis`` (estimation, no Qt).
"""
