"""``python -m gbuftools``: the same as the ``gbuf`` command."""

from gbuftools.cli import main

# Guarded, so that a worker process that imports this module (multiprocessing's spawn does,
# for `python -m gbuftools evaluate --jobs N`) does not run the command again.
if __name__ == "__main__":
    main()
