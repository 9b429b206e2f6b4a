"""The rotation syntax's text forms as one line, for error messages and help text.

No numpy here: ``psdbake --help`` shows it in ``pose --joint``'s help at startup, and
:mod:`psdbake.rig.rotation` (which parses the forms) imports numpy.
"""

from __future__ import annotations

#: The text forms, for error messages and help text.
TEXT_FORMS = "euler:X,Y,Z[:ORDER] (degrees, ORDER e.g. XYZ), quat:x,y,z,w, axis:x,y,z,DEG, identity"
#: The forms measured on the rig (a joint's, from its rest pose), for joints only.
RIG_FORMS = (
    "bend:DEG (about the joint's main axis in the clips, see inspect), "
    "world_axis:X,Y,Z,DEG (about a world-space axis at bind)"
)
#: Every form a joint's rotation may take (``pose --joint`` and a spec pose's joints).
JOINT_FORMS = f"{TEXT_FORMS}, {RIG_FORMS}"
