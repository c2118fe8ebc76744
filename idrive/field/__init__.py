"""Fields from the farm's own files, and the worked rows back to it.

A farm already has its rows: the seeding machine's as-planted lines and AB lines live in its
farm-management software as ISO 11783-10 TaskData (ISOXML) or as GeoJSON exported from it. Typing
them again by hand into a mission file, in the total station's grid, is where a field goes wrong.
This room reads those files (``idrive.field.sources``), fits their lines to the one field step the
robot drives (``idrive.field.fit``: parallel straight rows, their spacing, heading and order, with
the residuals reported) and writes the task log the farm software reads back
(``idrive.field.isoxml_out``). Reading a recording is review's work (``idrive.review.fieldlog``),
which hands the spans it found to this room to write.
"""
