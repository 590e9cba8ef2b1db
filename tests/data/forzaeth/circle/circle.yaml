free_thresh: 0.196
image: circle.png
negate: 0
occupied_thresh: 0.65
origin:
- -5.572593307495118
- -5.155619812011719
- 0
resolution: 0.05000000074505806
