"""A first-in first-out window of rows that is always one contiguous array.

The on-line engines keep what they computed ahead (corrections, disturbances) for the
samples their preview will read; the preview reads them as one (N_L, d) block at every
step, so they are kept contiguous: rows are appended at the end of a buffer twice the
capacity and moved to its front when the end is reached (amortised O(1) per row).
"""

from __future__ import annotations

import numpy as np


class SlidingWindow:
    """A FIFO of fixed-width rows whose contents are always one contiguous array (O(1) amortised)."""

    def __init__(self, width: int, capacity: int) -> None:
        self._buf = np.zeros((2 * capacity, width))
        self._a = self._b = 0

    def __len__(self) -> int:
        return self._b - self._a

    def clear(self) -> None:
        self._a = self._b = 0

    def push(self, row: np.ndarray) -> None:
        """Append a row (at most ``capacity`` rows are held at once)."""
        if self._b == self._buf.shape[0]:
            n = self._b - self._a
            self._buf[:n] = self._buf[self._a : self._b]
            self._a, self._b = 0, n
        self._buf[self._b] = row
        self._b += 1

    def _room(self, n_new: int) -> None:
        """Make room for ``n_new`` more rows at the end (moved to the front, or a larger buffer)."""
        if self._b + n_new > self._buf.shape[0]:
            n = self._b - self._a
            if n + n_new > self._buf.shape[0]:
                buf = np.zeros((2 * (n + n_new), self._buf.shape[1]))
                buf[:n] = self._buf[self._a : self._b]
                self._buf = buf
            else:
                self._buf[:n] = self._buf[self._a : self._b]
            self._a, self._b = 0, n

    def push_rows(self, rows: np.ndarray) -> None:
        """Append several rows at once (the buffer grows when they do not fit)."""
        n_new = rows.shape[0]
        self._room(n_new)
        self._buf[self._b : self._b + n_new] = rows
        self._b += n_new

    def push_columns(self, *parts: np.ndarray) -> None:
        """Append rows given as blocks of columns, (n, w_1), (n, w_2), .. (w_1 + w_2 + .. the width):
        written in place, without joining them first."""
        n_new = parts[0].shape[0]
        self._room(n_new)
        c = 0
        for part in parts:
            w = part.shape[1]
            self._buf[self._b : self._b + n_new, c : c + w] = part
            c += w
        self._b += n_new

    def pop(self) -> np.ndarray:
        """Remove and return the first row."""
        self._a += 1
        return self._buf[self._a - 1]

    def drop_first(self, n: int) -> None:
        """Remove the first ``n`` rows (at most all of them)."""
        self._a = min(self._a + n, self._b)

    def drop_last(self, n: int = 1) -> None:
        """Remove the last ``n`` rows (at most all of them)."""
        self._b = max(self._b - max(n, 0), self._a)

    def view(self) -> np.ndarray:
        return self._buf[self._a : self._b]
