# Built-in scene after the paper: a plain acrylic token whose top and right edges and corner lie
# inside the reachable area; past them the surface drops 6 mm to the bed and the fingertip
# partly or wholly leaves the token.
name: token_edge
description: the plain token's top and right edges and corner, reachable past the edges
workspace_mm: [65.0, 65.0, 160.0, 160.0]
