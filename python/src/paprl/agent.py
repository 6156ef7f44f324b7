"""``python -m paprl.agent module:Class --env HOST:PORT --class NAME``: serves an
``ObjectAgent`` subclass as one object (``paprl.sdk`` holds the SDK itself; this module only
runs it, so that ``-m`` does not execute a module the package has already imported)."""

from paprl.sdk import main

if __name__ == "__main__":
    raise SystemExit(main())
