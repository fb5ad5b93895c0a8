"""``python -m pipeline``: route authoring, collection, training, evaluation, studies."""

from pipeline.cli import main

raise SystemExit(main())
