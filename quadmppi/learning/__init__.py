"""Learning the dynamics: training, checkpoints and open-loop prediction error.

``training`` (configs, data windows, training loops), ``checkpoints`` (save / safe load,
``get_model``) and ``prediction`` (open-loop prediction error).
"""
