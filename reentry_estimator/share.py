"""Where the package's data files are: the config/ that belongs to the running code."""

import sys
from pathlib import Path


def config_dir():
    """The source tree's config/ when running from it, else the installed share/.../config."""
    source = Path(__file__).resolve().parent.parent / "config"
    if source.is_dir():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("reentry_estimator")) / "config"
    except (ImportError, LookupError, OSError):
        return Path(sys.prefix) / "share" / "reentry_estimator" / "config"
