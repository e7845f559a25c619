"""The 3-D review view (viser), started in-process by the app and reached only through its proxy.

* :mod:`labeler.hub`: one viser server per sequence, the websocket ticket check, client sessions;
* :mod:`labeler.scene`: the shared scene of a sequence, kept live from the database;
* :mod:`labeler.session` (the review actions, the handlers of the GUI buttons) on
  :mod:`labeler.client` (one client's selection, panel and commits, always through
  ``app.services``); :mod:`labeler.drawing` and :mod:`labeler.display`: the draw box, the
  rectangle selection and the display toggles as plain state and pure geometry;
* :mod:`labeler.panel`: the viser GUI and client-scoped nodes of one client;
* :mod:`labeler.state`, :mod:`labeler.geometry`, :mod:`labeler.history`: what is shown, and how.
"""
