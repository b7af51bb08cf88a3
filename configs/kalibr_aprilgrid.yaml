# Kalibr's AprilGrid, in Kalibr's own format (loads directly: tag 0 at the bottom-left of Kalibr's
# drawing, whose tags are rotated 180 degrees from OpenCV's corner order, so rgbt stores it as
# id_order right_to_left; 2-bit black border; tagSpacing is a ratio of tagSize).
target_type: 'aprilgrid'
tagCols: 6
tagRows: 6
tagSize: 0.088
tagSpacing: 0.3
