"""The Hydra config tree of ``ssprog`` (one folder per config group). It lives in the checkout's
top-level ``conf/`` and is the package ``ssprog.conf`` through the link ``src/ssprog/conf``; a
wheel carries it as data, so that an installed wheel finds it as an editable checkout does.

The apps search it as ``pkg://ssprog.conf`` (`CONF_PATH`); code that composes without an app
(``initialize_config_dir``, the precheck) uses the folder itself (`CONF_DIR`). A user's own
config folder is added with Hydra's ``--config-dir DIR``. Importing this module imports nothing
else: it sits below every other layer.
"""

from pathlib import Path

CONF_DIR = Path(__file__).resolve().parent
CONF_PATH = "pkg://ssprog.conf"
