#!/usr/bin/env python3
"""Resizes a PNG with Pillow's bilinear filter, as MobileSAM's preprocessing
does (torchvision's resize of a PIL image): the reference lcec's Rust
re-implementation is checked against byte for byte (tests/sam.rs).

Usage: pil_resize.py IN.png OUT.png WIDTH HEIGHT   (needs Pillow)
"""

import sys

from PIL import Image


def main():
    src, dst, width, height = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
    Image.open(src).convert("RGB").resize((width, height), Image.BILINEAR).save(dst)


if __name__ == "__main__":
    main()
