"""The topic contract is declared once (fts_control.ros.topics): the README shows it, the QoS agree."""
from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

from fts_control.ros import qos, topics

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_topic_table_is_the_generated_one():
    text = README.read_text()
    start = text.index("<!-- topics:")
    body = text[text.index("\n", start) + 1:text.index("<!-- /topics -->")]
    assert body == topics.markdown(), "README topic table is stale: paste `python -m fts_control.ros.topics`"


def test_qos_words_match_the_profiles():
    for name, words in topics.QOS_TEXT.items():
        prof = getattr(qos, name)
        rel = {ReliabilityPolicy.RELIABLE: "reliable", ReliabilityPolicy.BEST_EFFORT: "best effort"}[prof.reliability]
        dur = {DurabilityPolicy.VOLATILE: "volatile", DurabilityPolicy.TRANSIENT_LOCAL: "transient local"}[
            prof.durability]
        assert prof.history == HistoryPolicy.KEEP_LAST
        assert words == f"{rel}, {dur}, keep last {prof.depth}", name
    assert {t.qos for t in topics.TOPICS} <= set(topics.QOS_TEXT)


def test_every_joint_state_topic_has_names_and_fields():
    for t in topics.TOPICS:
        if t.type == topics.JOINT_STATE:
            assert t.names and t.fields and set(t.fields) <= {"position", "velocity", "effort"}, t.name
