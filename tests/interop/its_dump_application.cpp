#include "its_dump_application.hpp"
#include <vanetza/asn1/cpm.hpp>
#include <vanetza/asn1/denm.hpp>
#include <vanetza/asn1/packet_visitor.hpp>
#include <vanetza/common/byte_order.hpp>
#include <boost/variant/apply_visitor.hpp>
#include <iostream>

using namespace vanetza;

ItsDumpApplication::ItsDumpApplication(uint16_t port) : port_(port) {}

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
