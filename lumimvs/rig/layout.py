"""The LED box and its picture: six square faces of LEDs, unfolded as a vertical cross.

The cross is the box unfolded as seen from inside (the paper's ``fig:device``, right). The grid
has 4 x 3 tiles of ``n x n`` LEDs; ``+x`` (the face opposite the camera) is the centre tile::

             [ +z ]            top
      [ +y ] [ +x ] [ -y ]     left wall, far wall, right wall
             [ -z ]            bottom
             [ -x ]            camera wall

Neighbouring tiles share an edge of the box, so a smooth pattern on the box is a smooth picture.
Picture rows go down, columns go right; image pixel (r, c) of a tile is one LED.
LED index order: faces in ``FACES`` order, then row-major within the face tile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lumimvs.errors import RigError

#: face name -> (tile row, tile col, emission normal, column direction u, row direction v)
_FACE_GEOMETRY = {
    "+x": ((1, 1), (-1, 0, 0), (0, -1, 0), (0, 0, -1)),
    "-x": ((3, 1), (1, 0, 0), (0, -1, 0), (0, 0, 1)),
    "+y": ((1, 0), (0, -1, 0), (1, 0, 0), (0, 0, -1)),
    "-y": ((1, 2), (0, 1, 0), (-1, 0, 0), (0, 0, -1)),
    "+z": ((0, 1), (0, 0, -1), (0, -1, 0), (1, 0, 0)),
    "-z": ((2, 1), (0, 0, 1), (0, -1, 0), (-1, 0, 0)),
}
FACES = ("+x", "-x", "+y", "-y", "+z", "-z")


@dataclass(frozen=True)
class BoxLayout:
    """Geometry of a box of six ``n x n`` LED faces.

    Attributes:
        leds_per_side: LEDs along each edge of a face (64 in the paper's rig).
        pitch: distance between neighbouring LEDs, mm.
        half_extent: distance of the faces from the origin along x, y, z (mm); faces sit at
            ``x = +-half_extent[0]`` etc.
    """

    leds_per_side: int
    pitch: float
    half_extent: tuple[float, float, float]

    def __post_init__(self):
        n, pitch, h = self.leds_per_side, self.pitch, self.half_extent
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise RigError(None, "leds.box.leds_per_side", f"must be a positive integer, got {n!r}")
        if not (np.isfinite(pitch) and pitch > 0):
            raise RigError(None, "leds.box.pitch", f"must be a positive number, got {pitch!r}")
        if len(h) != 3 or not all(np.isfinite(v) and v > 0 for v in h):
            raise RigError(None, "leds.box.half_extent", f"must be 3 positive numbers, got {h!r}")
        span = (n - 1) * pitch / 2
        for axis, name in ((0, "x"), (1, "y"), (2, "z")):
            # The LEDs of a face must lie inside the neighbouring faces.
            others = [h[a] for a in range(3) if a != axis]
            if span >= min(others):
                raise RigError(None, "leds.box", f"faces of {n} LEDs at pitch {pitch} mm do not fit in the box along {name}")

    @property
    def n_leds(self) -> int:
        return 6 * self.leds_per_side**2

    @property
    def image_shape(self) -> tuple[int, int]:
        """(rows, cols) of the cross picture."""
        return 4 * self.leds_per_side, 3 * self.leds_per_side

    def geometry(self) -> tuple[np.ndarray, np.ndarray]:
        """LED positions ``(L, 3)`` and emission normals ``(L, 3)``, in LED index order."""
        n = self.leds_per_side
        offs = (np.arange(n) - (n - 1) / 2) * self.pitch
        rr, cc = np.meshgrid(offs, offs, indexing="ij")
        pos, nor = [], []
        for face in FACES:
            _, normal, u, v = _FACE_GEOMETRY[face]
            normal, u, v = (np.asarray(a, dtype=np.float64) for a in (normal, u, v))
            axis = int(np.argmax(np.abs(normal)))
            centre = np.zeros(3)
            centre[axis] = -normal[axis] * self.half_extent[axis]
            p = centre + cc[..., None] * u + rr[..., None] * v
            pos.append(p.reshape(-1, 3))
            nor.append(np.broadcast_to(normal, (n * n, 3)))
        return np.concatenate(pos), np.concatenate(nor).copy()

    def face_index(self) -> np.ndarray:
        """``(L,)`` index into ``FACES`` of each LED."""
        return np.repeat(np.arange(6), self.leds_per_side**2)

    def pixel_of_led(self) -> tuple[np.ndarray, np.ndarray]:
        """Row and column ``(L,)`` of each LED in the cross picture."""
        n = self.leds_per_side
        r, c = np.divmod(np.arange(n * n), n)
        rows, cols = [], []
        for face in FACES:
            (tr, tc), *_ = _FACE_GEOMETRY[face]
            rows.append(tr * n + r)
            cols.append(tc * n + c)
        return np.concatenate(rows), np.concatenate(cols)

    def to_image(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Per-LED values ``(L,)`` or ``(L, C)`` -> cross picture ``(4n, 3n)`` or ``(4n, 3n, C)``.

        Pixels outside the six tiles get ``fill``.
        """
        values = np.asarray(values)
        if values.shape[:1] != (self.n_leds,):
            raise ValueError(f"expected {self.n_leds} per-LED values, got shape {values.shape}")
        img = np.full(self.image_shape + values.shape[1:], fill, dtype=values.dtype)
        r, c = self.pixel_of_led()
        img[r, c] = values
        return img

    def from_image(self, image: np.ndarray) -> np.ndarray:
        """Cross picture ``(4n, 3n[, C])`` -> per-LED values ``(L[, C])``; inverse of ``to_image``."""
        image = np.asarray(image)
        if image.shape[:2] != self.image_shape:
            raise ValueError(f"expected an LED picture of shape {self.image_shape}, got {image.shape[:2]}")
        r, c = self.pixel_of_led()
        return image[r, c]

    def valid_mask(self) -> np.ndarray:
        """``(4n, 3n)`` bool: True where a pixel is an LED."""
        return self.to_image(np.ones(self.n_leds, dtype=bool), fill=False)

    def to_dict(self) -> dict:
        return {"leds_per_side": int(self.leds_per_side), "pitch": float(self.pitch),
                "half_extent": [float(v) for v in self.half_extent]}
