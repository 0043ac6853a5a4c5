"""Finding the package's executables the way ``ros2 run`` does.

ros2run asks the ament index for the package prefix and runs ``<prefix>/lib/<package>/<name>``;
no PATH lookup is involved, so this works for a colcon install and for ``pip install .`` alike.
"""

import os

PACKAGE = "reentry_estimator"


def find_executable(name):
    """The path of executable ``name`` of this package; LookupError says what is missing."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(PACKAGE)
    except (PackageNotFoundError, OSError) as error:
        raise LookupError(f"package '{PACKAGE}' is not in the ament index "
                          f"(AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH', '')!r}): {error}") from None
    path = os.path.join(prefix, "lib", PACKAGE, name)
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise LookupError(f"no executable '{name}' in {os.path.dirname(path)}")
    return path
