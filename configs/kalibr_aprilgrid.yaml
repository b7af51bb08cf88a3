# Kalibr's AprilGrid, in Kalibr's own format (loads directly: tag 0 at the bottom-left,
# 2-bit black border, tagSpacing is a ratio of tagSize).
target_type: 'aprilgrid'
tagCols: 6
tagRows: 6
tagSize: 0.088
tagSpacing: 0.3
