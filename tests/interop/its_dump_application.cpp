#include "its_dump_application.hpp"
#include <vanetza/asn1/cpm.hpp>
#include <vanetza/asn1/denm.hpp>
#include <vanetza/asn1/packet_visitor.hpp>
#include <vanetza/btp/ports.hpp>
#include <vanetza/common/byte_order.hpp>
#include <vanetza/facilities/cam_functions.hpp>
#include <vanetza/geonet/areas.hpp>
#include <vanetza/units/length.hpp>
#include <boost/variant/apply_visitor.hpp>
#include <chrono>
#include <cstdlib>
#include <functional>
#include <iostream>

using namespace vanetza;

ItsDumpApplication::ItsDumpApplication(uint16_t port) : port_(port) {}

ItsDumpApplication::ItsDumpApplication(uint16_t port, PositionProvider& positioning, Runtime& runtime) :
    port_(port), positioning_(&positioning), runtime_(&runtime)
{
    const char* station = std::getenv("SOCKTAP_DENM_STATION");
    if (port_ == 2002 && station) {
        station_id_ = std::strtoul(station, nullptr, 10);
        runtime_->schedule(std::chrono::seconds(1), std::bind(&ItsDumpApplication::originate, this, std::placeholders::_1), this);
    }
}

// One DENM (v1): management container only (with a 1 s transmission interval, so that a
// repeater may repeat it), a fresh action id each time; TimestampIts is
// milliseconds since 2004-01-01 (TAI; the leap seconds since then are ignored here: the
// receiver's freshness window is what this exercises, not the clock).
void ItsDumpApplication::originate(Clock::time_point)
{
    runtime_->schedule(std::chrono::seconds(1), std::bind(&ItsDumpApplication::originate, this, std::placeholders::_1), this);
    auto position = positioning_->position_fix();
    if (!has_horizontal_position(position)) {
        return;
    }
    asn1::r1::Denm message;
    message->header.protocolVersion = 1;
    message->header.messageID = ItsPduHeader__messageID_denm;
    message->header.stationID = station_id_;
    ManagementContainer_t& m = message->denm.management;
    m.actionID.originatingStationID = station_id_;
    m.actionID.sequenceNumber = ++sequence_;
    const auto unix_ms = std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
    const std::uint64_t its_ms = static_cast<std::uint64_t>(unix_ms) - 1072915200000ull;
    asn_uint642INTEGER(&m.detectionTime, its_ms);
    asn_uint642INTEGER(&m.referenceTime, its_ms);
    facilities::copy(position, m.eventPosition);
    m.stationType = StationType_roadSideUnit;
    // EN 302 637-3 §6.1.3: a DENM that is to be repeated carries its transmission interval.
    m.transmissionInterval = vanetza::asn1::allocate<TransmissionInterval_t>();
    *m.transmissionInterval = 1000;
    std::string error;
    if (!message.validate(error)) {
        std::cerr << "DENM origin: invalid DENM: " << error << std::endl;
        return;
    }
    DownPacketPtr packet { new DownPacket() };
    packet->layer(OsiLayer::Application) = std::move(message);
    DataRequest request;
    request.its_aid = aid::DEN;
    request.transport_type = geonet::TransportType::GBC;
    request.communication_profile = geonet::CommunicationProfile::ITS_G5;
    geonet::Area area;
    geonet::Circle circle;
    circle.r = 1000.0 * units::si::meters;
    area.shape = circle;
    area.position.latitude = position.latitude;
    area.position.longitude = position.longitude;
    request.destination = area;
    auto confirm = Application::request(request, std::move(packet));
    std::cout << "DENM ORIGIN station=" << station_id_ << " seq=" << sequence_ << " accepted=" << (confirm.accepted() ? 1 : 0) << std::endl;
}

ItsDumpApplication::PortType ItsDumpApplication::port()
{
    return host_cast<uint16_t>(port_);
}

void ItsDumpApplication::indicate(const DataIndication& ind, UpPacketPtr packet)
{
    const char* what = "?";
    bool ok = false;
    long station = -1;
    if (port_ == 2009) {
        what = "CPM";
        asn1::PacketVisitor<asn1::r2::Cpm> visitor;
        auto cpm = boost::apply_visitor(visitor, *packet);
        ok = static_cast<bool>(cpm);
        if (cpm) {
            station = (*cpm)->header.stationId;
        }
    } else if (port_ == 2002) {
        asn1::PacketVisitor<asn1::r2::Denm> v2;
        auto denm2 = boost::apply_visitor(v2, *packet);
        if (denm2 && (*denm2)->header.protocolVersion == 2) {
            what = "DENMv2";
            ok = true;
            station = (*denm2)->header.stationId;
        } else {
            asn1::PacketVisitor<asn1::r1::Denm> v1;
            auto denm1 = boost::apply_visitor(v1, *packet);
            what = "DENMv1";
            ok = static_cast<bool>(denm1) && (*denm1)->header.protocolVersion == 1;
            if (denm1) {
                station = (*denm1)->header.stationID;
            }
        }
    }
    // The destination is an area for GeoBroadcasts and empty for single-hop broadcasts.
    const bool area = ind.destination.type() == typeid(geonet::Area);
    std::cout << "DUMP " << what << " port=" << port_ << " decoded=" << (ok ? "ok" : "fail")
        << " station=" << station << " gbc=" << (area ? 1 : 0) << std::endl;
}
