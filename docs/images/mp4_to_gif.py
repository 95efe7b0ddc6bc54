"""An evaluation video (``evaluate.py ... video=N``) as a small GIF for the README.

    python docs/images/mp4_to_gif.py outputs/best/video/videos/shielded_attention_seed0/highway-v0-episode-0.mp4 docs/images/best_agent.gif

Every third frame (the MP4 has one per simulation step, played at twice real time; the GIF keeps
that pace at 10 frames/s), on one 16-colour palette shared by all frames, so that the road's
unchanged pixels compress. Needs ``pip install -e ".[video]"`` (imageio) and Pillow.
"""

import sys

import imageio.v2 as imageio
import numpy as np
from PIL import Image


def main(mp4: str, gif: str, every: int = 3) -> None:
    frames = [frame for frame in imageio.get_reader(mp4)][::every]  # list() asks a length it lacks
    palette = Image.fromarray(np.concatenate(frames[::20], axis=0)).quantize(
        colors=16, method=Image.Quantize.FASTOCTREE
    )
    images = [
        Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames
    ]
    images[0].save(
        gif, save_all=True, append_images=images[1:], duration=100, loop=0, optimize=True
    )


if __name__ == "__main__":
    main(*sys.argv[1:3])
