"""The 3-D review view (viser), started in-process by the app and reached only through its proxy.

* :mod:`labeler.hub`: one viser server per sequence, the websocket ticket check, client sessions;
* :mod:`labeler.scene`: the shared scene of a sequence, kept live from the database;
* :mod:`labeler.session`, :mod:`labeler.drawing`, :mod:`labeler.display`: one client's review state
  and actions (the handlers of the GUI buttons), always through ``app.services``;
* :mod:`labeler.panel`: the viser GUI and client-scoped nodes of one client;
* :mod:`labeler.state`, :mod:`labeler.geometry`, :mod:`labeler.history`: what is shown, and how.
"""
