"""The recorder's rule for second writers on a one-producer topic (transport/dds/writers.py)."""

from vshp_ros.transport.dds.writers import WriterWatch

T = "/vshp/setpoints"


def test_the_first_writer_heard_is_the_own_one_and_another_alive_at_once_is_a_second_writer():
    w = WriterWatch(window_s=1.0)
    assert w.classify(T, "gov", 0.0) == 0
    assert w.classify(T, "spoof", 0.5) == 1
    assert w.classify(T, "gov", 0.6) == 0
    assert w.first_message(T, "spoof") and not w.first_message(T, "gov")
    rep = w.report()[T]
    assert rep["own"] == "gov" and rep["own_messages"] == 2 and rep["second_writers"]["spoof"]["messages"] == 1
    assert rep["second_writers"]["spoof"]["topic"] == T + "/second_writer_1"


def test_a_writer_after_the_own_one_went_silent_succeeds_it():
    w = WriterWatch(window_s=1.0)
    w.classify(T, "gov", 0.0)
    assert w.classify(T, "gov_restarted", 2.5) == 0
    assert w.report()[T]["successions"] == [{"from": "gov", "to": "gov_restarted", "silent_s": 2.5}]


def test_a_seeded_own_writer_that_has_not_written_yet_keeps_the_topic_against_an_early_spoofer():
    """The CI failure this guards: under load the spoofer wrote before the run's governor, and
    was taken for the run's own writer; the governor's messages went to second_writer_1."""
    w = WriterWatch(window_s=1.0)
    w.seed(T, "gov")
    alive = {"gov"}
    assert w.classify(T, "spoof", 0.0, lambda g: g in alive) == 1
    assert w.classify(T, "spoof", 5.0, lambda g: g in alive) == 1  # however long the governor is quiet
    assert w.classify(T, "gov", 5.1, lambda g: g in alive) == 0
    assert w.report()[T]["successions"] == []


def test_a_seeded_own_writer_that_left_before_writing_is_succeeded():
    w = WriterWatch(window_s=1.0)
    w.seed(T, "gov")
    assert w.classify(T, "gov_restarted", 3.0, lambda g: False) == 0
    assert w.report()[T]["successions"] == [{"from": "gov", "to": "gov_restarted", "silent_s": None}]
