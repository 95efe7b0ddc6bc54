kind: tensorboard   # needs pip install -e ".[logging]"
