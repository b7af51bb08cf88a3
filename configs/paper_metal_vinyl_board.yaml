# The paper's metal-and-vinyl AprilTag board: vinyl tags (cut on a Cricut Maker) on an oxidised
# aluminium plate. Two tags fall on holes in the plate and are never detected: list them here.
type: apriltag_grid
family: tag36h11
border_bits: 1
rows: 5
cols: 7
tag_size_m: 0.08
tag_spacing_m: 0.024
first_id: 0
excluded_ids: [12, 22]
