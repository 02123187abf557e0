"""Where the screen goes: to the studio's panel, or to the 3D room beside it.

The simulated room is needed by the Robot tab only; on every other tab (labelling above all) the panel should have
the screen. viser 1.1.1 sends no tab-change event to the server, so the room is asked for with one control above
the tabs ("Show the 3D room"), and a patrol asks for it itself. The panel is docked left and its width set through
viser's own placement API (`gui.main_panel.set_width`), replayed to clients that connect later: no client patch.
"""

from __future__ import annotations

import viser

#: The panel's width while the room is hidden: more than any screen, so the client's own guard (viser's dock
#: keeps MIN_CANVAS_PX = 120 px of scene) leaves the room a sliver and gives the panel the rest of the window.
WIDE_PX = 4000
#: The panel's width beside the room: the room gets the rest (about 60 % of a 1400 px window).
ROOM_PX = 560
LABEL = "Show the 3D room"


class RoomLayout:
    """The one control that gives the screen to the room or to the panel, for every connected client."""

    def __init__(self, server: viser.ViserServer, room: bool) -> None:
        self.server = server
        self.room = room  # False: no room in the scene (`studio serve --no-robot`), the panel always wide
        self.toggle = server.gui.add_checkbox(
            LABEL,
            initial_value=False,
            hint="the simulated robot's room, for the Robot tab; off, the panel has the screen",
            visible=room,
        )
        self.toggle.on_update(lambda _e: self.apply())
        server.gui.main_panel.dock_left()
        self.apply()

    @property
    def showing_room(self) -> bool:
        return self.room and bool(self.toggle.value)

    def show_room(self, on: bool = True) -> None:
        """Give the room its share of the screen (on) or give the screen to the panel (off)."""
        if self.toggle.value != on:
            self.toggle.value = on  # its callback applies the width
        else:
            self.apply()

    def apply(self) -> None:
        self.server.gui.main_panel.set_width(ROOM_PX if self.showing_room else WIDE_PX)
