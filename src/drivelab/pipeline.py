"""``python -m drivelab.pipeline`` (what users type): an alias of :mod:`drivelab.commands.pipeline`.

Imported, it is that module itself, so ``import drivelab.pipeline`` and the verb stay one module.
"""

import sys

from drivelab.commands import pipeline as _command

if __name__ == "__main__":
    sys.exit(_command.main())
sys.modules[__name__] = _command
