"""`python -m stiacciato …`: the command line without the console script on PATH (a venv not
activated, a checkout run with PYTHONPATH=src)."""

from .cli import main

if __name__ == "__main__":    # not when a worker process imports the main module again
    main()
