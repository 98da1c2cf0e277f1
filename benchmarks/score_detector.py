"""Score the shipped detector as the service runs it and write results/detector.json + .md.

Needs the training venv (pycocotools, swarmtrack_train): ``.venv-train/bin/python
benchmarks/score_detector.py --frame-step 3 --update-manifest --synthetic synthetic_val=/tmp/synth/val``.
The same command as ``python -m swarmtrack_train.score``; see that module for the splits and rules.
"""

from swarmtrack_train.score import main

if __name__ == "__main__":
    main()
