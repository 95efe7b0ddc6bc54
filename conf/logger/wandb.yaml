kind: wandb   # needs pip install -e ".[logging]" and a W&B login
project: safelane
