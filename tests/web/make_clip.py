"""Writes a Y4M clip (4:2:0, BT.601 limited range, as Chromium's fake camera reads it) of a real sequence,
with each frame's index drawn into its top-left corner (16 cells of 4x4 px, most significant bit first,
white = 1; web/app.js reads it with ?tags=1), and the ground truth as JSON.
Usage: python make_clip.py SEQUENCE_DIR OUT.y4m OUT.json [FPS]"""
import json
import os
import re
import sys

import cv2
import numpy as np


def main():
    seq, out, gt_out = sys.argv[1:4]
    fps = int(sys.argv[4]) if len(sys.argv) > 4 else 8
    img = os.path.join(seq, 'img')
    files = sorted(f for f in os.listdir(img) if f.lower().endswith(('.jpg', '.png')))
    gt = [[float(v) for v in re.split(r'[,\t ]+', l.strip())] for l in open(os.path.join(seq, 'groundtruth_rect.txt')) if l.strip()]
    first = cv2.imread(os.path.join(img, files[0]))
    h, w = first.shape[0] // 2 * 2, first.shape[1] // 2 * 2
    with open(out, 'wb') as f:
        f.write(f'YUV4MPEG2 W{w} H{h} F{fps}:1 Ip A1:1 C420jpeg\n'.encode())
        for i, name in enumerate(files[:len(gt)]):
            bgr = cv2.imread(os.path.join(img, name))[:h, :w].copy()
            for b in range(16):
                bgr[0:4, 4 * b:4 * b + 4] = 255 if (i >> (15 - b)) & 1 else 0
            f.write(b'FRAME\n')
            yuv = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420).astype(np.float32)  # full range
            yuv[:h] = 16 + yuv[:h] * (219 / 255)
            yuv[h:] = 128 + (yuv[h:] - 128) * (224 / 255)
            f.write(np.clip(np.round(yuv), 0, 255).astype(np.uint8).tobytes())
    json.dump({'width': w, 'height': h, 'fps': fps, 'frames': len(gt), 'gt': gt}, open(gt_out, 'w'))


if __name__ == '__main__':
    main()
