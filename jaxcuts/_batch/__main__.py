"""``python -m jaxcuts._batch SWEEP --out DIR ...`` (the same as ``jaxcuts batch``).

Workers unpickle `run_job` by its module path, ``jaxcuts._batch.jobs``; this file only parses the
command line, so nothing a worker needs is defined in ``__main__``.
"""

import sys

from jaxcuts._batch.cli import main

if __name__ == "__main__":
    sys.exit(main())
