"""Silhouette refinement of a pose (beyond the paper): the distance, then the rotation, from the image's colours.

A pose fixes the object's silhouette; the image says where the object's colours end. The pose's silhouette
(:mod:`service.silhouette`, drawn from the object's mesh) splits the pixels of a domain around it into inside
and outside, and a split scores by how much it tells about the pixels' colours (:mod:`.score`): the object's
colours inside, the background's outside. The pixels within about ``exclusion_px`` of the boundary count in
neither region (they mix both colours). With ``RefineConfig.parts`` the mesh's parts of one colour
(:mod:`service.parts`, from its vertex colours) are regions too, and the rotation search turns about all three
camera axes.

Modules, in the order a refinement runs them:

* :mod:`.config`: :class:`RefineConfig` (the searches' grids and ranges) and :class:`TooSmallToRefineError`;
* :mod:`.window`: the image window one pose is searched in, reduced to at most ``max_side_px``;
* :mod:`.score`: the colour-separation score of a hypothesis;
* :mod:`.translation`: the scale and shift of the silhouette, hence the distance and the viewing ray;
* :mod:`.rotation`: the angles about the camera's axes;
* :mod:`.pose`: :func:`refine_pose`, the translation, then ``rotation_rounds`` times the rotation and the
  translation again.

Occluders inside the silhouette count as not the object's colours; the search ranges (``scale_range``,
``shift_range_px``, ``rotation_range_deg``) bound what any image can do to a pose.
"""
